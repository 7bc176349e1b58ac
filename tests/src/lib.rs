//! emtrack's end-to-end harness: the tests in `tests/tests/` run the real binaries that
//! `cargo test --workspace` builds next to them, and check what they print and write.
//!
//! Pipeline tests go through [`Pipeline`], a thin wrapper of `emtrack_supervisor::harness`
//! (the same harness `emtrack bench` uses): a run config derived from `config/demo.toml` with a
//! unique iceoryx2 prefix, namespace and vehicle per test, the launcher's machine-readable
//! events read on a thread (readiness, pids, exits and progress are typed events, never sleeps
//! or scraped text), bounded waits, and a `Drop` that stops the launcher and kills every
//! process it started, so a failed assertion never leaks processes into later tests.

#![forbid(unsafe_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Condvar, Mutex, PoisonError};
use std::time::Duration;

pub use emtrack_supervisor::Event;
pub use emtrack_supervisor::harness::{self, Isolation, alive, signal};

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

/// How many pipelines the tests of one binary run at once. Cargo runs as many tests at a time
/// as there are cores (two here); a demo pipeline waits on its 50 Hz camera and uses about a
/// quarter of a core (a whole suite run: 2 min 52 s of CPU in 12 min 27 s), less than the
/// Monte Carlo test that may run beside it anyway, so two pipelines side by side leave each
/// the time it needs. A test whose figures are the machine's own speed runs [`alone`].
pub const PIPELINES_AT_ONCE: u32 = 2;

/// The pipeline slots in use, and how many [`alone`] tests wait for all of them.
struct Slots {
    taken: u32,
    alone_waiting: u32,
}

static SLOTS: Mutex<Slots> = Mutex::new(Slots {
    taken: 0,
    alone_waiting: 0,
});
static SLOT_FREED: Condvar = Condvar::new();

/// A test's share of the machine's pipelines, given back when dropped (a test that panicked
/// while holding it gives it back too, and poisons nothing).
#[must_use = "the slot is given back when dropped"]
pub struct PipelineSlot {
    weight: u32,
}

impl PipelineSlot {
    fn take(weight: u32) -> Self {
        let mut slots = SLOTS.lock().unwrap_or_else(PoisonError::into_inner);
        if weight == PIPELINES_AT_ONCE {
            slots.alone_waiting += 1;
        }
        // A waiting `alone` test goes first: no new pipeline starts while it waits, so it is
        // not starved by a stream of shared ones.
        while slots.taken + weight > PIPELINES_AT_ONCE
            || (weight < PIPELINES_AT_ONCE && slots.alone_waiting > 0)
        {
            slots = SLOT_FREED
                .wait(slots)
                .unwrap_or_else(PoisonError::into_inner);
        }
        if weight == PIPELINES_AT_ONCE {
            slots.alone_waiting -= 1;
        }
        slots.taken += weight;
        Self { weight }
    }
}

impl Drop for PipelineSlot {
    fn drop(&mut self) {
        let mut slots = SLOTS.lock().unwrap_or_else(PoisonError::into_inner);
        slots.taken -= self.weight;
        SLOT_FREED.notify_all();
    }
}

/// Held by a test that runs a whole pipeline: at most [`PIPELINES_AT_ONCE`] run at a time.
pub fn pipeline_slot() -> PipelineSlot {
    PipelineSlot::take(1)
}

/// Held by a test whose figures are the machine's speed (the bench, the soak, a process
/// spinning on every core, a rate or a loss of zero that a starved pipeline would miss): no
/// other pipeline runs beside it, since a pipeline starved by its neighbour loses frames, and
/// that is a speed figure for the benchmark, not a test failure.
pub fn alone() -> PipelineSlot {
    PipelineSlot::take(PIPELINES_AT_ONCE)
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

/// `config/<file>`, parsed and isolated by the harness: a unique namespace, iceoryx2 prefix
/// and vehicle name, the gateway on free loopback ports, the processes working in `config/`.
pub fn isolated_config(file: &str) -> (toml::Table, Isolation) {
    let path = config_dir().join(file);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    let mut config: toml::Table =
        toml::from_str(&text).unwrap_or_else(|e| panic!("{file} is not valid TOML: {e}"));
    let isolation = harness::isolate(&mut config, &format!("test_{}", unique()), &config_dir())
        .expect("isolated");
    (config, isolation)
}

/// `config/demo.toml`, isolated ([`isolated_config`]).
pub fn demo_config() -> (toml::Table, Isolation) {
    isolated_config("demo.toml")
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
    harness::process_table(config, name)
        .unwrap_or_else(|| panic!("no process `{name}` in the config"))
}

/// Bound on the final position error of a clean live run (the Rust or the Python detector,
/// poses from the simulator or from ROS 2): one suite run's "run figures" lines gave
/// 0.002–0.02 m, the Monte Carlo's final RMSE on the same sweep is 0.014 m. Tried once: the
/// sensor position taken 0.15 m off (a mount's lever arm forgotten) ends the demo 0.150 m off
/// and fails it, where the earlier 0.2 m bound passed. (A 5-pixel centroid bias does not: the
/// demo ends 1 m from the emitter, where it is millimetres.)
pub const CLEAN_RUN_ERROR_M: f64 = 0.1;

/// Bound on the final position error of a run through a fault (a process killed, hung or
/// stopped and resumed, bad frames refused) or with the paper's simpler peak detector: the same
/// suite run gave 0.007–0.043 m; the track has had less time since its restart.
pub const DEGRADED_RUN_ERROR_M: f64 = 0.2;

/// A running `emtrack run`, through the one harness of `emtrack-supervisor`, with its own
/// temp directory; dropping it stops the launcher and kills everything it started.
pub struct Pipeline {
    run: harness::Run,
    _dir: TempDir,
}

impl std::ops::Deref for Pipeline {
    type Target = harness::Run;
    fn deref(&self) -> &harness::Run {
        &self.run
    }
}

impl std::ops::DerefMut for Pipeline {
    fn deref_mut(&mut self) -> &mut harness::Run {
        &mut self.run
    }
}

impl Pipeline {
    /// `config/demo.toml`, isolated ([`demo_config`]), started for `duration_s` and past
    /// readiness: for a test that needs neither the config nor its isolation afterwards (the
    /// run keeps its own prefix, for [`harness::Run::leftovers`]).
    pub fn demo(duration_s: f64) -> Self {
        let (config, isolation) = demo_config();
        let mut run = Self::start(&config, &isolation, duration_s);
        run.ready();
        run
    }

    /// Starts `emtrack run` on `config` for `duration_s`.
    pub fn start(config: &toml::Table, isolation: &Isolation, duration_s: f64) -> Self {
        Self::start_with_args(config, isolation, duration_s, &[])
    }

    /// [`Pipeline::start`] with more arguments of `emtrack run` (e.g. `--record FILE`).
    pub fn start_with_args(
        config: &toml::Table,
        isolation: &Isolation,
        duration_s: f64,
        args: &[std::ffi::OsString],
    ) -> Self {
        Self::start_wrapped(&[], config, isolation, duration_s, args)
    }

    /// [`Pipeline::start_with_args`] with the launcher started through `wrapper` (see
    /// [`harness::Run::start_wrapped`]).
    pub fn start_wrapped(
        wrapper: &[std::ffi::OsString],
        config: &toml::Table,
        isolation: &Isolation,
        duration_s: f64,
        args: &[std::ffi::OsString],
    ) -> Self {
        let dir = TempDir::new("pipeline");
        let run = harness::Run::start_wrapped(
            wrapper,
            &binary("emtrack"),
            config,
            &isolation.bus,
            Some(duration_s),
            dir.path(),
            Stdio::inherit(),
            args,
        )
        .expect("emtrack run starts");
        Self { run, _dir: dir }
    }

    /// Waits for every process to be ready, or panics with what the launcher said.
    pub fn ready(&mut self) {
        assert!(
            self.run.wait_ready(Duration::from_secs(30)),
            "the pipeline did not come up:\n{}",
            self.run.output()
        );
    }

    /// Waits for `n` seconds of the run (progress events), or panics.
    pub fn seconds(&mut self, n: usize) {
        assert!(
            self.run.wait_seconds(n),
            "no progress:\n{}",
            self.run.output()
        );
    }

    /// Waits (bounded) for the launcher to exit; its status and the summary.
    pub fn finish(&mut self, timeout: Duration) -> (ExitStatus, serde_json::Value) {
        let (status, summary) = self.run.finish(timeout).unwrap_or_else(|e| panic!("{e:#}"));
        // Beside a failed assertion (the harness shows a test's stderr then), what the run
        // measured.
        eprintln!(
            "run figures ({}): final_position_error_m {} rmse_last_half_m {} final_status {}",
            std::thread::current().name().unwrap_or("?"),
            summary["final_position_error_m"],
            summary["rmse_last_half_m"],
            summary["final_status"]
        );
        (status, summary)
    }

    /// [`Pipeline::finish`] of a run that must end cleanly: its summary, or a panic (at the
    /// caller) with what the launcher said and why the run was unhealthy.
    #[track_caller]
    pub fn finish_ok(&mut self, timeout: Duration) -> serde_json::Value {
        let (status, summary) = self.finish(timeout);
        assert!(
            status.success(),
            "{}\n{:#}",
            self.run.output(),
            summary["unhealthy"]
        );
        summary
    }
}

/// The Python packages the tests use as independent peers, pinned: the iceoryx2 bindings of the
/// same version as ours (`examples/python/detector.py`), Zenoh's own Python client (the
/// attacker of the public endpoint, the ground-station example), numpy, pymavlink (the fake
/// autopilot `tests/python/fake_autopilot.py`), and Foxglove's MCAP reader with its protobuf
/// decoder and the Foxglove schemas (the reader of recordings, `tests/python/read_mcap.py`), and
/// `websockets` (the Foxglove WebSocket client of `emtrack view`), and `rosbags` (the ROS 2
/// decoder of the gateway's rmw_zenoh topics), and Stone Soup (the multi-target tracking peer).
pub const PYTHON_PACKAGES: &[&str] = &[
    "iceoryx2==0.10.0",
    "eclipse-zenoh==1.10.2",
    "numpy==2.4.6",
    "pymavlink==2.4.50",
    "mcap==1.6.0",
    "mcap-protobuf-support==0.6.0",
    "foxglove-schemas-protobuf==0.4.0",
    // The WebSocket client that speaks Foxglove's protocol to `emtrack view`
    // (`tests/python/foxglove_client.py`).
    "websockets==15.0.1",
    // mcap's chunk decompressors (its dependencies, pinned).
    "lz4==4.4.5",
    "zstandard==0.26.0",
    // The ROS 2 peer without ROS (`tests/python/ros2_peer.py`): CDR, Jazzy's message
    // definitions and the RIHS01 type hash, pure Python; then its dependencies, pinned.
    "rosbags==0.11.9",
    "apsw==3.55.0.0",
    "backports.zstd==1.9.0",
    "ruamel.yaml==0.19.1",
    "typing_extensions==4.16.0",
    // Stone Soup, the peer of the multi-target tracker (`bench/stonesoup_compare.py`), then its
    // dependencies, pinned.
    "stonesoup==1.9.1",
    "scipy==1.17.1",
    "matplotlib==3.11.2",
    "contourpy==1.3.3",
    "cycler==0.12.1",
    "fonttools==4.69.1",
    "kiwisolver==1.5.1",
    "pillow==13.0.0",
    "pyparsing==3.3.4",
    "python-dateutil==4.0.0",
    "packaging==26.4",
    "plotly==7.2.0",
    "narwhals==2.31.0",
    "ordered-set==4.1.0",
    "pymap3d==3.2.0",
    "rtree==1.4.1",
    "utm==0.9.0",
    "tzdata==2026.6",
];

/// The Python interpreter of a virtual environment with [`PYTHON_PACKAGES`], made once under
/// `target/py-venv` (from PyPI, with the machine's `python3`) and reused while its package list
/// is unchanged.
pub fn python() -> PathBuf {
    static VENV: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    VENV.get_or_init(|| {
        let exe = std::env::current_exe().expect("the test knows its own path");
        let target = exe
            .ancestors()
            .nth(3)
            .expect("test executables live in target/<profile>/deps");
        let venv = target.join("py-venv");
        let python = venv.join("bin/python");
        let marker = venv.join("emtrack-packages.txt");
        let wanted = PYTHON_PACKAGES.join("\n");
        if std::fs::read_to_string(&marker).ok().as_deref() == Some(wanted.as_str())
            && python.is_file()
        {
            return python;
        }
        succeed(
            Command::new("python3")
                .args(["-m", "venv", "--clear"])
                .arg(&venv),
        );
        succeed(
            Command::new(&python)
                .args([
                    "-m",
                    "pip",
                    "install",
                    "--quiet",
                    "--disable-pip-version-check",
                ])
                .args(PYTHON_PACKAGES),
        );
        std::fs::write(&marker, wanted).expect("venv marker");
        python
    })
    .clone()
}

/// Runs `cmd` to its end and returns its output; a failure is a panic with what it printed.
#[track_caller]
pub fn succeed(cmd: &mut Command) -> std::process::Output {
    let out = cmd.output().unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{cmd:?}: {}\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// The environment variable that makes a missing system program a failure instead of a
/// skipped test (`.ci/run` sets it: CI has every program, so a skip there would hide a test).
pub const REQUIRE_ALL_ENV: &str = "EMTRACK_REQUIRE_ALL";

/// Whether `program` is on PATH, for a test that needs it (`why`). Without it the test is
/// skipped, and says so on the terminal (written past the test harness's capture, once per
/// program); with [`REQUIRE_ALL_ENV`] set it panics instead. The build script of this crate
/// already said, before any test ran, which programs are missing and what they skip.
pub fn program(program: &str, why: &str) -> bool {
    let found = std::env::var_os("PATH")
        .is_some_and(|path| std::env::split_paths(&path).any(|dir| dir.join(program).is_file()));
    found
        || skipped(&format!(
            "`{program}` is not on PATH (it {why}); install it to run this test"
        ))
}

/// Whether this machine gives the test what it checks (`has`: a capability, a device); else
/// the test is skipped, saying `missing` once, or, with [`REQUIRE_ALL_ENV`] set (CI, which runs
/// as root and has every device), fails: there a skip would hide the test.
pub fn capable(has: bool, missing: &str) -> bool {
    has || skipped(missing)
}

/// Says `why` once on the terminal (past the harness's capture) and returns false; panics
/// under [`REQUIRE_ALL_ENV`].
fn skipped(why: &str) -> bool {
    use std::io::Write;
    static SAID: Mutex<Vec<String>> = Mutex::new(Vec::new());
    assert!(
        std::env::var_os(REQUIRE_ALL_ENV).is_none(),
        "{why}, and {REQUIRE_ALL_ENV} is set"
    );
    let mut said = SAID.lock().unwrap_or_else(|e| e.into_inner());
    if !said.iter().any(|s| s == why) {
        said.push(why.to_owned());
        let _ = writeln!(std::io::stderr(), "skipped: {why}");
    }
    false
}

/// Every document a newcomer reads: the top-level pages, services/README.md and docs/*.md,
/// which the docs tests hold against the code (paths, configs, command lines).
pub fn documents() -> Vec<PathBuf> {
    let root = repo_dir();
    let mut docs: Vec<PathBuf> = [
        "README.md",
        "CONTRIBUTING.md",
        "BENCHMARKS.md",
        "RELIABILITY.md",
        "services/README.md",
    ]
    .iter()
    .map(|f| root.join(f))
    .collect();
    let mut in_docs: Vec<PathBuf> = std::fs::read_dir(root.join("docs"))
        .expect("docs/")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "md"))
        .collect();
    in_docs.sort();
    docs.extend(in_docs);
    docs
}

/// The repository's root.
pub fn repo_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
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

/// What `tests/python/read_mcap.py` (PyPI's `mcap`, independent of our writer) read of the
/// recording `file` (`stream`: record by record, for a file without footer).
pub fn read_mcap(file: &Path, stream: bool) -> serde_json::Value {
    let mut cmd = std::process::Command::new(python());
    cmd.arg(repo_dir().join("tests/python/read_mcap.py"))
        .arg(file);
    if stream {
        cmd.arg("--stream");
    }
    let out = cmd.output().expect("python runs");
    assert!(
        out.status.success(),
        "read_mcap.py {}: {}\n{}",
        file.display(),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

/// Adds a recorder `[[process]]` first in the demo's start order (as a deployment would list
/// it), with `extra` keys in its table.
pub fn with_recorder(config: &mut toml::Table, path: &Path, extra: &[(&str, toml::Value)]) {
    let mut table = toml::Table::new();
    table.insert("path".into(), path.to_string_lossy().into_owned().into());
    table.insert("camera_info".into(), "camera.yaml".into());
    for (k, v) in extra {
        table.insert((*k).into(), v.clone());
    }
    let mut process = toml::Table::new();
    process.insert("name".into(), "recorder".into());
    process.insert("executable".into(), "emtrack-recorder".into());
    process.insert("config".into(), table.into());
    config
        .get_mut("process")
        .and_then(|p| p.as_array_mut())
        .expect("[[process]]")
        .insert(0, process.into());
}

/// Messages [`read_mcap`] read on `topic`.
pub fn read_count(r: &serde_json::Value, topic: &str) -> u64 {
    r["channels"][topic]["count"].as_u64().unwrap_or(0)
}

/// Reading a run summary (`emtrack run --summary`, or any JSON report a command wrote) in tests:
/// a missing figure is a panic that names it, never a default.
pub mod summary {
    use serde_json::Value;

    /// `v[key]` as a count.
    pub fn count(v: &Value, key: &str) -> u64 {
        v[key]
            .as_u64()
            .unwrap_or_else(|| panic!("`{key}` is not a count in {v:#}"))
    }

    /// `v[key]` as a number.
    pub fn number(v: &Value, key: &str) -> f64 {
        v[key]
            .as_f64()
            .unwrap_or_else(|| panic!("`{key}` is not a number in {v:#}"))
    }

    /// A counter a process published about its own work.
    pub fn counter(summary: &Value, process: &str, name: &str) -> u64 {
        summary["counters"][process][name]
            .as_u64()
            .unwrap_or_else(|| panic!("no counter {process}.{name}"))
    }

    /// The report of process `name` in `summary["processes"]`.
    pub fn process<'a>(summary: &'a Value, name: &str) -> &'a Value {
        summary["processes"]
            .as_array()
            .and_then(|ps| ps.iter().find(|p| p["name"] == name))
            .unwrap_or_else(|| panic!("no process `{name}` in {summary:#}"))
    }

    /// The frame accounting reconciled (the launcher's check that every frame sent is an
    /// estimate or a loss with a cause: `emtrack_launch::accounting`) and its `sent` is the
    /// camera's own count. Returns the losses.
    pub fn reconciled(s: &Value) -> serde_json::Map<String, Value> {
        let a = &s["accounting"];
        assert_eq!(a["reconciled"], true, "{a:#}");
        assert_eq!(a["sent"], s["counters"]["camera"]["frames"], "{a:#}");
        a["lost"].as_object().expect("lost").clone()
    }
}
