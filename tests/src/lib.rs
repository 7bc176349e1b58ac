//! emtrack's end-to-end harness: the tests in `tests/tests/` run the real binaries that
//! `cargo test --workspace` builds next to them, and check what they print and write.
//!
//! Pipeline tests go through [`Pipeline`]: a run config derived from `config/demo.toml` with a
//! unique iceoryx2 prefix and a unique namespace per test, the launcher's stdout read on a thread
//! (readiness and child pids come from its lines, never from sleeps), bounded waits, and a
//! `Drop` that stops the launcher and kills every process it started, so a failed assertion
//! never leaks processes into later tests.

#![forbid(unsafe_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;

/// Path of a workspace binary built in the same profile as the running test.
///
/// The test executable lives in `target/<profile>/deps/`; the binaries one level up. Cargo
/// builds a package's binaries only for that package's own integration tests, so every service
/// crate has one (`tests/command_line.rs`, see [`check_service_command_line`]): that is what makes
/// `cargo test --workspace` on a clean clone build every binary this harness starts. A missing
/// binary means the harness was run on its own: build the workspace first.
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test knows its own path");
    let dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("test executables live in target/<profile>/deps");
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} is not built: run `cargo test --release --workspace` (or `cargo build --release --bins`) first",
        path.display()
    );
    path
}

static COUNTER: AtomicUsize = AtomicUsize::new(0);

/// A token unique to this test process and call: `<pid>_<n>`.
pub fn unique() -> String {
    format!(
        "{}_{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )
}

/// A fresh directory under the system temp dir, removed when dropped.
pub struct TempDir(PathBuf);

impl TempDir {
    /// Creates `<tmp>/emtrack-<tag>-<unique>`.
    pub fn new(tag: &str) -> Self {
        let path = std::env::temp_dir().join(format!("emtrack-{tag}-{}", unique()));
        std::fs::create_dir_all(&path).expect("temp dir");
        Self(path)
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The repository's `config/` directory.
pub fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
}

/// A free TCP port on loopback (bound and released: a small race, accepted in tests).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// `config/demo.toml`, parsed, with a unique namespace, iceoryx2 prefix and vehicle name, and
/// the gateway on free loopback ports (see [`gateway_endpoints`]).
pub fn demo_config() -> (toml::Table, String) {
    let text = std::fs::read_to_string(config_dir().join("demo.toml")).expect("config/demo.toml");
    let mut config: toml::Table = toml::from_str(&text).expect("demo.toml is valid TOML");
    let id = unique();
    let prefix = format!("emtrack_test_{id}_");
    let run = config
        .get_mut("run")
        .and_then(|r| r.as_table_mut())
        .expect("[run]");
    run.insert("namespace".into(), format!("test{id}").into());
    run.insert("iceoryx2_prefix".into(), prefix.clone().into());
    let (public, command) = (free_port(), free_port());
    let gateway = process(&mut config, "gateway")["config"]
        .as_table_mut()
        .expect("gateway config");
    gateway.insert("vehicle".into(), format!("t{id}").into());
    let listen = |port: u16| {
        let mut set = toml::Table::new();
        set.insert(
            "listen/endpoints".into(),
            format!("[\"tcp/127.0.0.1:{port}\"]").into(),
        );
        toml::Value::Table(set)
    };
    gateway["zenoh"]
        .as_table_mut()
        .expect("[zenoh]")
        .insert("set".into(), listen(public));
    let command_link = gateway["command"].as_table_mut().expect("[command]");
    command_link["zenoh"]
        .as_table_mut()
        .expect("[command.zenoh]")
        .insert("set".into(), listen(command));
    command_link.insert("endpoint".into(), format!("tcp/127.0.0.1:{command}").into());
    (config, prefix)
}

/// The gateway's vehicle name and its public and command endpoints in `config`.
pub fn gateway_endpoints(config: &toml::Table) -> (String, String, String) {
    let gateway = config["process"]
        .as_array()
        .and_then(|ps| ps.iter().find(|p| p["name"].as_str() == Some("gateway")))
        .expect("a gateway process");
    let g = &gateway["config"];
    let endpoint = |v: &toml::Value| {
        let list: Vec<String> =
            serde_json::from_str(v["set"]["listen/endpoints"].as_str().expect("set"))
                .expect("json");
        list[0].clone()
    };
    (
        g["vehicle"].as_str().expect("vehicle").to_owned(),
        endpoint(&g["zenoh"]),
        endpoint(&g["command"]["zenoh"]),
    )
}

/// A Zenoh client config (JSON5) connecting to `endpoint`, with credentials if given, written
/// to `dir/<name>.json5`.
pub fn client_config(
    dir: &Path,
    name: &str,
    endpoint: &str,
    credentials: Option<(&str, &str)>,
) -> PathBuf {
    let auth = credentials.map_or(String::new(), |(u, p)| {
        format!(r#", transport: {{ auth: {{ usrpwd: {{ user: "{u}", password: "{p}" }} }} }}"#)
    });
    let text = format!(
        r#"{{ mode: "client", connect: {{ endpoints: ["{endpoint}"] }}, scouting: {{ multicast: {{ enabled: false }} }}{auth} }}"#
    );
    let path = dir.join(format!("{name}.json5"));
    std::fs::write(&path, text).expect("client config");
    path
}

/// The `[[process]]` table named `name`.
pub fn process<'a>(config: &'a mut toml::Table, name: &str) -> &'a mut toml::Table {
    config
        .get_mut("process")
        .and_then(|p| p.as_array_mut())
        .and_then(|ps| {
            ps.iter_mut()
                .filter_map(|p| p.as_table_mut())
                .find(|p| p.get("name").and_then(|n| n.as_str()) == Some(name))
        })
        .unwrap_or_else(|| panic!("no process `{name}` in the config"))
}

/// A running `emtrack run`.
pub struct Pipeline {
    launcher: Option<Child>,
    lines: mpsc::Receiver<String>,
    /// Every line the launcher printed so far.
    pub output: Vec<String>,
    /// Pids of every process the launcher started.
    pub started: Vec<(String, u32)>,
    summary: PathBuf,
    /// The run's iceoryx2 prefix.
    pub prefix: String,
    _dir: TempDir,
}

impl Pipeline {
    /// The directory the run config was written to (its processes' working directory).
    pub fn dir(&self) -> &Path {
        self._dir.path()
    }

    /// Writes `config` (and camera.yaml and zenoh/ beside it) to a temp dir and starts `emtrack run` on it
    /// for `duration_s`.
    pub fn start(config: &toml::Table, prefix: &str, duration_s: f64) -> Self {
        let dir = TempDir::new("pipeline");
        std::fs::copy(
            config_dir().join("camera.yaml"),
            dir.path().join("camera.yaml"),
        )
        .expect("copy camera.yaml");
        std::fs::create_dir_all(dir.path().join("zenoh")).expect("zenoh dir");
        for entry in std::fs::read_dir(config_dir().join("zenoh"))
            .expect("config/zenoh")
            .flatten()
        {
            std::fs::copy(
                entry.path(),
                dir.path().join("zenoh").join(entry.file_name()),
            )
            .expect("copy zenoh config");
        }
        let config_path = dir.path().join("run.toml");
        std::fs::write(&config_path, toml::to_string(config).expect("serializable"))
            .expect("write run config");
        let summary = dir.path().join("summary.json");
        let mut launcher = Command::new(binary("emtrack"))
            .arg("run")
            .arg(&config_path)
            .arg("--duration")
            .arg(duration_s.to_string())
            .arg("--summary")
            .arg(&summary)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("emtrack run starts");
        let stdout = launcher.stdout.take().expect("piped stdout");
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Self {
            launcher: Some(launcher),
            lines,
            output: Vec::new(),
            started: Vec::new(),
            summary,
            prefix: prefix.to_owned(),
            _dir: dir,
        }
    }

    /// Waits (at most `timeout`) for a line containing `needle`; returns it.
    pub fn wait_for(&mut self, needle: &str, timeout: Duration) -> Option<String> {
        let end = Instant::now() + timeout;
        loop {
            let left = end.checked_duration_since(Instant::now())?;
            let line = self.lines.recv_timeout(left).ok()?;
            self.record(&line);
            if line.contains(needle) {
                return Some(line);
            }
        }
    }

    fn record(&mut self, line: &str) {
        if let Some(rest) = line.strip_prefix("started ")
            && let Some((name, pid)) = rest.split_once(" pid=")
            && let Ok(pid) = pid.trim().parse()
        {
            self.started.push((name.to_owned(), pid));
        }
        self.output.push(line.to_owned());
    }

    /// The launcher's pid.
    pub fn launcher_pid(&self) -> u32 {
        self.launcher.as_ref().map_or(0, |l| l.id())
    }

    /// The latest pid of process `name`.
    pub fn pid(&self, name: &str) -> Option<u32> {
        self.started
            .iter()
            .rev()
            .find(|(n, _)| n == name)
            .map(|(_, p)| *p)
    }

    /// Waits (at most `timeout`) for the launcher to exit; returns its status and the summary.
    pub fn finish(&mut self, timeout: Duration) -> (ExitStatus, serde_json::Value) {
        let end = Instant::now() + timeout;
        let mut launcher = self.launcher.take().expect("not finished yet");
        let status = loop {
            while let Ok(line) = self.lines.try_recv() {
                self.record(&line);
            }
            if let Some(status) = launcher.try_wait().expect("wait on the launcher") {
                break status;
            }
            if Instant::now() > end {
                let _ = launcher.kill();
                let _ = launcher.wait();
                panic!(
                    "emtrack run did not finish within {timeout:?}:\n{}",
                    self.output.join("\n")
                );
            }
            if let Ok(line) = self.lines.recv_timeout(Duration::from_millis(200)) {
                self.record(&line);
            }
        };
        while let Ok(line) = self.lines.recv_timeout(Duration::from_millis(200)) {
            self.record(&line);
        }
        let text = std::fs::read_to_string(&self.summary).unwrap_or_else(|e| {
            panic!(
                "no summary ({e}); launcher said:\n{}",
                self.output.join("\n")
            )
        });
        (
            status,
            serde_json::from_str(&text).expect("summary is JSON"),
        )
    }

    /// Files of this run's prefix left in `/dev/shm` and `/tmp/iceoryx2`.
    pub fn leftovers(&self) -> Vec<PathBuf> {
        fn walk(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
            let Ok(entries) = std::fs::read_dir(dir) else {
                return;
            };
            for e in entries.flatten() {
                let path = e.path();
                if path.is_dir() {
                    walk(&path, prefix, out);
                } else if e.file_name().to_string_lossy().starts_with(prefix) {
                    out.push(path);
                }
            }
        }
        let mut out = Vec::new();
        walk(Path::new("/dev/shm"), &self.prefix, &mut out);
        walk(Path::new("/tmp/iceoryx2"), &self.prefix, &mut out);
        out
    }
}

/// Whether process `pid` still exists (a zombie counts as gone: it has exited).
pub fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| {
            !s.split(')')
                .nth(1)
                .is_some_and(|r| r.trim_start().starts_with('Z'))
        })
        .unwrap_or(false)
}

/// Sends `signal` to `pid`.
pub fn signal(pid: u32, signal: Signal) {
    let _ = kill(Pid::from_raw(pid as i32), signal);
}

impl Drop for Pipeline {
    fn drop(&mut self) {
        if let Some(mut launcher) = self.launcher.take() {
            // Ask the launcher to stop its children in order, then make sure of it.
            signal(launcher.id(), Signal::SIGTERM);
            let end = Instant::now() + Duration::from_secs(15);
            while Instant::now() < end && launcher.try_wait().ok().flatten().is_none() {
                let _ = self.lines.recv_timeout(Duration::from_millis(100));
            }
            let _ = launcher.kill();
            let _ = launcher.wait();
        }
        for (_, pid) in &self.started {
            if alive(*pid) {
                signal(*pid, Signal::SIGKILL);
            }
        }
    }
}

/// Runs `exe` with a broken or absent configuration and checks the answer a deployer needs: a
/// non-zero exit and a message naming the file and the key, never a panic. Also checks `--help`.
///
/// Every service crate calls this from its own integration test, which has a second purpose: it
/// makes cargo build that service's binary for `cargo test --workspace` (see [`binary`]).
pub fn check_service_command_line(exe: &str) {
    let run = |args: &[&str]| {
        let out = Command::new(exe)
            .args(args)
            .env("RUST_LOG", "error")
            .output()
            .unwrap_or_else(|e| panic!("starting {exe}: {e}"));
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            !text.contains("panicked"),
            "{exe} {args:?} panicked:\n{text}"
        );
        (out.status, text)
    };
    let (status, text) = run(&["--help"]);
    assert!(
        status.success() && text.contains("--config"),
        "{exe} --help: {status}\n{text}"
    );

    let dir = TempDir::new("command_line");
    let cases = [
        ("unknown_key.toml", "frobnicate = 1\n", "frobnicate"),
        ("wrong_type.toml", "bus = 3\n", "bus"),
        ("not_toml.toml", "bus = [\n", "line 1"),
    ];
    for (file, text_in, named) in cases {
        let path = dir.path().join(file);
        std::fs::write(&path, text_in).expect("write a config");
        let path = path.to_str().expect("a UTF-8 temp path");
        let (status, text) = run(&["--config", path]);
        assert_eq!(
            status.code(),
            Some(1),
            "{exe} with {file}: {status}\n{text}"
        );
        assert!(
            text.contains(path) && text.contains(named),
            "{exe}: the message for {file} names neither the file nor `{named}`:\n{text}"
        );
    }
    let missing = dir.path().join("absent.toml");
    let missing = missing.to_str().expect("a UTF-8 temp path");
    let (status, text) = run(&["--config", missing]);
    assert_eq!(
        status.code(),
        Some(1),
        "{exe} with a missing config: {status}\n{text}"
    );
    assert!(
        text.contains(missing),
        "{exe}: the missing file is not named:\n{text}"
    );
}
