//! The remote interface end to end: the real pipeline with its gateway, and the real
//! `emtrack watch` / `emtrack query` binaries as remote Zenoh clients on loopback, each test on
//! its own ports, vehicle name, iceoryx2 prefix and namespace.

use std::io::{BufRead, BufReader};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use emtrack_tests::summary::counter;
use emtrack_tests::{
    Event, Pipeline, PipelineSlot, alone, binary, client_config, config_dir, demo_config,
    pipeline_slot, process, signal,
};
use nix::sys::signal::Signal;
use serde_json::Value;

/// How far a remote planner's command may be from the vehicle planner's for the same estimate
/// (only the sensor position differs: see `a_remote_planner_follows_the_vehicle_over_zenoh`).
/// One suite run: 250 commands matched, the worst 0.18 m/s apart; a remote planner that flew
/// the other way would be about twice the 2.5 m/s speed limit off.
const WORST_COMMAND_DIFFERENCE_MPS: f64 = 0.5;

fn emtrack(args: &[&str]) -> Output {
    Command::new(binary("emtrack"))
        .args(args)
        .output()
        .expect("emtrack runs")
}

/// [`emtrack`] that must succeed; else a panic (at the caller) with what it said on stderr.
#[track_caller]
fn emtrack_ok(args: &[&str]) -> Output {
    let out = emtrack(args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs `tests/python/<script>` with `args` in the test venv; the JSON figures it prints last.
fn python_figures(script: &str, args: &[&str]) -> Value {
    let out = Command::new(emtrack_tests::python())
        .arg(emtrack_tests::repo_dir().join("tests/python").join(script))
        .args(args)
        .output()
        .expect("python runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{script}: {text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(text.lines().last().unwrap_or("")).expect("the figures")
}

fn lines(o: &Output) -> Vec<Value> {
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// A demo pipeline with its gateway, past readiness and two seconds of tracking, holding a
/// pipeline slot.
struct Demo {
    run: Pipeline,
    vehicle: String,
    public: String,
    command: String,
    _slot: PipelineSlot,
}

impl Demo {
    fn start(seconds: f64) -> Self {
        Self::start_with(seconds, |_, _, _| {})
    }

    /// `edit` may change the run config; it gets the vehicle name and public endpoint.
    fn start_with(seconds: f64, edit: impl FnOnce(&mut toml::Table, &str, &str)) -> Self {
        Self::start_in(pipeline_slot(), seconds, edit)
    }

    /// [`Demo::start`] with no other pipeline beside it ([`alone`]): for a rate it measures.
    fn start_alone(seconds: f64) -> Self {
        Self::start_in(alone(), seconds, |_, _, _| {})
    }

    fn start_in(
        slot: PipelineSlot,
        seconds: f64,
        edit: impl FnOnce(&mut toml::Table, &str, &str),
    ) -> Self {
        let (mut config, iso) = demo_config();
        let g = iso.gateway.clone().expect("the demo has a gateway");
        let (vehicle, public, command) = (g.vehicle, g.public, g.command);
        edit(&mut config, &vehicle, &public);
        let mut run = Pipeline::start(&config, &iso, seconds);
        run.ready();
        run.seconds(2);
        Self {
            run,
            vehicle,
            public,
            command,
            _slot: slot,
        }
    }

    /// Waits for the end of the run, which must be clean; returns the summary.
    fn finish(&mut self) -> Value {
        let (status, summary) = self.run.finish(Duration::from_secs(60));
        assert!(status.success(), "{}", self.run.output());
        summary
    }
}

#[test]
fn estimates_reach_a_remote_subscriber_at_the_full_rate() {
    let mut demo = Demo::start_alone(14.0);
    let (vehicle, public) = (demo.vehicle.clone(), demo.public.clone());
    let key = format!("emtrack/{vehicle}/target0/estimate");
    let out = emtrack_ok(&[
        "watch",
        "--connect",
        &public,
        "--key",
        &key,
        "--seconds",
        "5",
        "--json",
        "--latency",
    ]);
    let mut samples = lines(&out);
    let summary = samples.pop().expect("a summary line");
    // The full rate is every estimate: from the first one seen to the last, none missing
    // (the estimator numbers them), whatever rate this machine ran the pipeline at. How fast
    // they came is the bench's figure (BENCHMARKS.md), printed here only.
    let seqs: Vec<u64> = samples
        .iter()
        .map(|l| {
            l["payload"]["seq"]
                .as_u64()
                .unwrap_or_else(|| panic!("no seq in {l}"))
        })
        .collect();
    assert!(
        seqs.len() >= 50,
        "{} estimates in 5 s: {summary}",
        seqs.len()
    );
    let gaps: Vec<(u64, u64)> = seqs
        .windows(2)
        .filter(|w| w[1] != w[0] + 1)
        .map(|w| (w[0], w[1]))
        .collect();
    assert!(
        gaps.is_empty(),
        "estimates missing or out of order over Zenoh: {gaps:?}"
    );
    assert_eq!(summary["samples"], seqs.len(), "{summary}");
    eprintln!(
        "remote rate {} Hz, latency (µs): {}",
        summary["rate_hz"], summary["latency_us"]
    );
    // The bincode twin carries its schema in the encoding.
    let key = format!("emtrack/{vehicle}/target0/estimate/bincode");
    let out = emtrack(&[
        "watch",
        "--connect",
        &public,
        "--key",
        &key,
        "--json",
        "--count",
        "3",
    ]);
    assert!(out.status.success());
    let first = &lines(&out)[0];
    assert_eq!(
        first["encoding"],
        "application/octet-stream;emtrack.Estimate.v1"
    );
    demo.finish();
}

#[test]
fn a_get_returns_the_latest_estimate_the_health_and_the_config() {
    let mut demo = Demo::start(12.0);
    let (vehicle, public) = (demo.vehicle.clone(), demo.public.clone());
    let out = emtrack_ok(&["query", "emtrack/**", "--connect", &public]);
    let replies = lines(&out);
    let by_key = |key: String| {
        replies
            .iter()
            .find(|r| r["key"] == key.as_str())
            .unwrap_or_else(|| panic!("no reply from {key} in {replies:?}"))
    };
    let estimate = by_key(format!("emtrack/{vehicle}/target0/estimate"));
    assert_eq!(estimate["encoding"], "application/json");
    assert_eq!(
        estimate["payload"]["position"].as_array().map(Vec::len),
        Some(3)
    );
    by_key(format!("emtrack/{vehicle}/target0/estimate/bincode"));
    let health = by_key(format!("emtrack/{vehicle}/health"));
    let processes = health["payload"]["processes"]
        .as_array()
        .expect("processes");
    let names: Vec<&str> = processes
        .iter()
        .filter_map(|p| p["process"].as_str())
        .collect();
    assert_eq!(
        names,
        ["estimator", "planner", "vehicle", "detector", "camera"],
        "the gateway's `processes`"
    );
    assert!(
        processes.iter().all(|p| p["alive"] == true),
        "{processes:?}"
    );
    let config_reply = by_key(format!("emtrack/{vehicle}/config"));
    assert!(
        config_reply["payload"]
            .as_str()
            .is_some_and(|t| t.contains("[run]"))
    );
    assert!(
        replies.iter().all(|r| r["ok"] == true),
        "a read got an error: {replies:?}"
    );
    demo.finish();
}

#[test]
fn a_killed_process_loses_its_liveliness_token_and_regains_it_on_restart() {
    let mut demo = Demo::start(14.0);
    let (vehicle, public) = (demo.vehicle.clone(), demo.public.clone());
    let mut watch = Command::new(binary("emtrack"))
        .args([
            "watch",
            "--connect",
            &public,
            "--seconds",
            "9",
            "--liveliness",
        ])
        .arg(format!("emtrack/{vehicle}/alive/**"))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("watch starts");
    let stdout = watch.stdout.take().expect("piped");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let wait = |needle: &str, timeout: Duration| {
        let end = Instant::now() + timeout;
        while let Some(left) = end.checked_duration_since(Instant::now()) {
            match rx.recv_timeout(left) {
                Ok(line) if line.contains(needle) => return true,
                Ok(_) => {}
                Err(_) => return false,
            }
        }
        false
    };
    let token = format!("emtrack/{vehicle}/alive/planner");
    assert!(
        wait(&format!("alive {token}"), Duration::from_secs(5)),
        "planner token never seen"
    );
    assert!(wait("watching liveliness", Duration::from_secs(5)));
    signal(
        demo.run.pid("planner").expect("planner pid"),
        Signal::SIGKILL,
    );
    let killed = Instant::now();
    assert!(
        wait(&format!("gone {token}"), Duration::from_secs(3)),
        "token not withdrawn"
    );
    eprintln!("token withdrawn {:?} after the kill", killed.elapsed());
    assert!(
        wait(&format!("alive {token}"), Duration::from_secs(5)),
        "token not back after the restart"
    );
    let _ = watch.wait();
    let s = demo.finish();
    let planner = emtrack_tests::summary::process(&s, "planner");
    assert_eq!(planner["restarts"], 1);
}

#[test]
fn commands_need_credentials_and_authorization_and_bad_ones_do_not_disturb_the_pipeline() {
    let mut demo = Demo::start(14.0);
    let (vehicle, public, command) = (
        demo.vehicle.clone(),
        demo.public.clone(),
        demo.command.clone(),
    );
    let key = format!("emtrack/{vehicle}/target0/command");
    // No credentials, on the public endpoint: refused with a reply naming the command endpoint.
    let out = emtrack(&[
        "query",
        &key,
        "--payload",
        "\"reset\"",
        "--connect",
        &public,
    ]);
    assert!(!out.status.success());
    let reply = &lines(&out)[0];
    assert_eq!(reply["ok"], false);
    assert!(
        reply["error"]
            .as_str()
            .is_some_and(|e| e.contains(&command)),
        "{reply}"
    );
    // No credentials, on the command endpoint: the link itself is refused (Zenoh says so as
    // it says a vehicle that is not up yet, so the query waits: `--wait-s` bounds it).
    let none = client_config(demo.run.dir(), "nobody", &command, None);
    let out = emtrack(&[
        "query",
        &key,
        "--payload",
        "\"reset\"",
        "--wait-s",
        "2",
        "--config",
        none.to_str().expect("utf8"),
    ]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("Unable to connect"),
        "{:?}",
        out
    );
    // Authenticated but not authorized (the ACL lists operators only): no reply.
    let observer = client_config(
        demo.run.dir(),
        "observer",
        &command,
        Some(("observer", "demo-observer-password")),
    );
    let out = emtrack(&[
        "query",
        &key,
        "--payload",
        "\"reset\"",
        "--timeout",
        "1",
        "--config",
        observer.to_str().expect("utf8"),
    ]);
    assert!(!out.status.success());
    assert!(
        lines(&out).is_empty(),
        "the observer got a reply: {:?}",
        lines(&out)
    );
    // The operator: applied, with the estimator's own answer.
    let operator = client_config(
        demo.run.dir(),
        "operator",
        &command,
        Some(("operator", "demo-operator-password")),
    );
    let operator = operator.to_str().expect("utf8");
    let out = emtrack_ok(&[
        "query",
        &key,
        "--payload",
        "\"reset\"",
        "--config",
        operator,
    ]);
    assert_eq!(lines(&out)[0]["payload"]["applied"], true);
    let out = emtrack(&[
        "query",
        &key,
        "--payload",
        r#"{"set_prior_range": {"mean_m": 6.0, "sigma_m": 3.0}}"#,
        "--config",
        operator,
    ]);
    assert!(out.status.success());
    // Malformed, invalid and oversized commands are refused with a reason.
    let oversized = format!("\"{}\"", "x".repeat(4096));
    for bad in [
        r#"{"launch": {}}"#,
        r#"{"set_prior_range": {"mean_m": -1.0, "sigma_m": 3.0}}"#,
        "not json",
        &oversized,
    ] {
        let out = emtrack(&["query", &key, "--payload", bad, "--config", operator]);
        assert!(!out.status.success(), "{bad:.40} was accepted");
        assert_eq!(lines(&out)[0]["ok"], false);
    }
    let s = demo.finish();
    assert_eq!(counter(&s, "estimator", "commands"), 2);
    assert_eq!(counter(&s, "gateway", "commands_applied"), 2);
    assert!(counter(&s, "gateway", "commands_refused") >= 4);
    assert!(counter(&s, "gateway", "commands_unauthenticated") >= 1);
    for p in s["processes"].as_array().expect("processes") {
        assert_eq!(p["restarts"], 0, "{p}");
    }
    assert!(s["final_position_error_m"].as_f64().expect("error") < 0.5);
}

#[test]
fn a_remote_planner_follows_the_vehicle_over_zenoh() {
    // The shipped ground-station config, pointed at this test's vehicle and port.
    let ground = std::fs::read_to_string(config_dir().join("ground.toml")).expect("ground.toml");
    let ground: toml::Table = toml::from_str(&ground).expect("ground.toml is valid TOML");
    let mut remote = ground["process"].as_array().expect("processes")[0]
        .as_table()
        .expect("a process")
        .clone();
    assert_eq!(
        remote["config"]["remote"]["zenoh_config"].as_str(),
        Some("zenoh/ground.json5")
    );
    // Its commands are read where it listens: the vehicle's public endpoint drops puts.
    let ground = format!(
        "tcp/127.0.0.1:{}",
        emtrack_tests::harness::free_port().expect("a free port")
    );
    let listen = ground.clone();
    // The vehicle's own planner's commands, recorded, to hold the remote planner's against.
    let dir = emtrack_tests::TempDir::new("remote-planner");
    let recording = dir.path().join("local.mcap");
    let mut demo = Demo::start_with(12.0, |config, vehicle, public| {
        emtrack_tests::with_recorder(config, &recording, &[]);
        let mut link = toml::Table::new();
        link.insert("vehicle".into(), vehicle.into());
        link.insert("connect".into(), vec![public.to_owned()].into());
        link.insert("listen".into(), vec![listen].into());
        remote["config"]
            .as_table_mut()
            .expect("[config]")
            .insert("remote".into(), link.into());
        config["process"]
            .as_array_mut()
            .expect("processes")
            .push(toml::Value::Table(remote));
        assert!(process(config, "remote-planner").contains_key("config"));
    });
    let vehicle = demo.vehicle.clone();
    // Two more seconds, so the remote planner has a converged track to follow.
    demo.run.seconds(2);
    let key = format!("emtrack/{vehicle}/cmd_vel");
    let out = emtrack(&[
        "watch",
        "--connect",
        &ground,
        "--key",
        &key,
        "--json",
        "--seconds",
        "5",
    ]);
    assert!(out.status.success());
    let remote: Vec<Value> = lines(&out)
        .into_iter()
        .filter_map(|l| l.get("payload").cloned())
        .collect();
    demo.finish();
    // The same guidance on the same estimates: each remote command equals the vehicle planner's
    // answer to that estimate (`estimate_seq`), but for the sensor position it was computed
    // with (the vehicle's planner reads the 200 Hz pose, the remote one the gateway's decimated
    // pose over Zenoh).
    let flight = emtrack_flight::read(&recording).expect("the recording");
    let local: std::collections::HashMap<u64, &emtrack_msgs::VelocityCommand> = flight
        .commands
        .iter()
        .map(|c| (c.estimate_seq, c))
        .collect();
    let (mut matched, mut valid, mut worst) = (0, 0, 0.0f64);
    for r in &remote {
        let seq = r["estimate_seq"].as_u64().expect("estimate_seq");
        let Some(l) = local.get(&seq) else { continue };
        matched += 1;
        assert_eq!(
            r["valid"],
            l.valid == 1,
            "estimate {seq}: remote {r}, local {l:?}"
        );
        let v: Vec<f64> = (0..3)
            .map(|i| r["velocity"][i].as_f64().expect("velocity"))
            .collect();
        let diff = (0..3)
            .map(|i| (v[i] - l.velocity[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        if l.valid == 1 {
            valid += 1;
            worst = worst.max(diff);
        }
    }
    eprintln!("{matched} commands matched, {valid} valid; worst difference {worst:.4} m/s");
    // Five seconds span most of a radial sweep: stretches where the track is observable
    // (valid commands) whatever the phase at which the window starts.
    assert!(
        matched >= 100,
        "{matched} of {} remote commands matched a local one",
        remote.len()
    );
    assert!(valid >= 10, "{valid} valid commands");
    assert!(worst < WORST_COMMAND_DIFFERENCE_MPS, "worst {worst} m/s");
}

/// The public endpoint is read-only for the peers that connect to it, attacked with two plain
/// `eclipse-zenoh` clients (PyPI, not our code): one subscribed to the estimates, the other
/// putting made-up estimates on the same key, deleting it, declaring a liveliness token among
/// the vehicle's and a queryable that answers with the made-up position. Nothing of it reaches
/// the subscriber, and the real estimates keep flowing.
#[test]
fn a_spoofed_put_on_the_public_endpoint_reaches_no_subscriber() {
    emtrack_tests::python();
    let mut demo = Demo::start(14.0);
    let r = python_figures(
        "spoof.py",
        &["--connect", &demo.public, "--vehicle", &demo.vehicle],
    );
    assert_eq!(r["spoofed"], 0, "a spoofed put reached a subscriber: {r}");
    assert_eq!(r["deletes"], 0, "{r}");
    assert_eq!(
        r["spoofed_replies"], 0,
        "a peer's queryable answered a get: {r}"
    );
    assert!(
        !r["tokens"].to_string().contains("intruder"),
        "a peer's liveliness token is listed: {r}"
    );
    assert!(r["tokens"].to_string().contains("alive/estimator"), "{r}");
    // 3 s of the attack and more: the real estimates went on at 50 Hz.
    assert!(r["real"].as_u64().expect("real") >= 100, "{r}");
    assert!(r["replies"].as_u64().expect("replies") >= 1, "{r}");
    demo.finish();
}

/// A CA and a certificate for `localhost` signed by it, made with `openssl` in `dir`.
fn tls_certificates(dir: &std::path::Path) {
    let openssl = |args: &[&str]| {
        let out = Command::new("openssl")
            .args(args)
            .current_dir(dir)
            .output()
            .expect("openssl runs");
        assert!(
            out.status.success(),
            "openssl {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let ec = [
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:prime256v1",
        "-nodes",
    ];
    openssl(
        &[
            &["req", "-x509"][..],
            &ec,
            &[
                "-keyout",
                "ca.key",
                "-out",
                "ca.crt",
                "-days",
                "2",
                "-subj",
                "/CN=emtrack test CA",
            ],
        ]
        .concat(),
    );
    openssl(
        &[
            &["req"][..],
            &ec,
            &[
                "-keyout",
                "vehicle.key",
                "-out",
                "vehicle.csr",
                "-subj",
                "/CN=localhost",
            ],
        ]
        .concat(),
    );
    std::fs::write(
        dir.join("san.cnf"),
        "subjectAltName=DNS:localhost,IP:127.0.0.1\n",
    )
    .expect("san.cnf");
    openssl(&[
        "x509",
        "-req",
        "-in",
        "vehicle.csr",
        "-CA",
        "ca.crt",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-out",
        "vehicle.crt",
        "-days",
        "2",
        "-extfile",
        "san.cnf",
    ]);
}

/// The public session over TLS, from the shipped `config/zenoh/remote-tls.json5` with the test's
/// certificates: a client that trusts the CA receives the estimates; a plain TCP client gets
/// nothing from the TLS port.
#[test]
fn estimates_reach_a_client_over_tls_and_plain_tcp_is_refused() {
    if !emtrack_tests::program("openssl", "makes this test's certificates") {
        return;
    }
    let dir = emtrack_tests::TempDir::new("tls");
    tls_certificates(dir.path());
    let port = emtrack_tests::harness::free_port().expect("a free port");
    let path = |f: &str| dir.path().join(f).display().to_string();
    let (key, cert, ca) = (path("vehicle.key"), path("vehicle.crt"), path("ca.crt"));
    let mut demo = Demo::start_with(14.0, |config, _, _| {
        let gateway = process(config, "gateway")["config"]
            .as_table_mut()
            .expect("config");
        let mut set = toml::Table::new();
        for (k, v) in [
            ("listen/endpoints", format!("[\"tls/localhost:{port}\"]")),
            (
                "transport/link/tls/listen_private_key",
                format!("\"{key}\""),
            ),
            (
                "transport/link/tls/listen_certificate",
                format!("\"{cert}\""),
            ),
            (
                "transport/link/tls/root_ca_certificate",
                format!("\"{ca}\""),
            ),
        ] {
            set.insert(k.into(), v.into());
        }
        let zenoh = gateway["zenoh"].as_table_mut().expect("[zenoh]");
        zenoh.insert("config".into(), "zenoh/remote-tls.json5".into());
        zenoh.insert("set".into(), set.into());
    });
    let client = dir.path().join("client-tls.json5");
    std::fs::write(
        &client,
        format!(
            r#"{{ mode: "client", connect: {{ endpoints: ["tls/localhost:{port}"] }},
               scouting: {{ multicast: {{ enabled: false }} }},
               transport: {{ link: {{ tls: {{ root_ca_certificate: "{ca}", verify_name_on_connect: true }} }} }} }}"#
        ),
    )
    .expect("client config");
    let client = client.display().to_string();
    let out = emtrack_ok(&[
        "watch",
        "--config",
        &client,
        "--count",
        "20",
        "--seconds",
        "8",
        "--json",
    ]);
    let estimates = lines(&out)
        .iter()
        .filter(|l| l["key"].as_str().is_some_and(|k| k.ends_with("/estimate")))
        .count();
    assert_eq!(estimates, 20, "estimates over TLS");
    // The same port without TLS: something listens there (a TCP connection is accepted), but a
    // plain Zenoh session gets no estimate from it.
    std::net::TcpStream::connect(("127.0.0.1", port)).expect("the TLS endpoint listens");
    let plain = format!("tcp/127.0.0.1:{port}");
    let out = emtrack(&[
        "watch",
        "--connect",
        &plain,
        "--count",
        "1",
        "--seconds",
        "3",
        "--json",
    ]);
    let read = lines(&out).iter().filter(|l| l["key"].is_string()).count();
    assert_eq!(read, 0, "plain TCP read estimates from the TLS port");
    demo.finish();
}

/// `emtrack view` started on any free port, killed and reaped if the test ends early.
struct View {
    child: std::process::Child,
    port: u16,
}

impl View {
    /// Starts the view on `endpoint` for `seconds`, writing its counts to `summary`; waits
    /// (bounded) for the line that names its port.
    fn start(endpoint: &str, vehicle: &str, seconds: f64, summary: &std::path::Path) -> Self {
        let mut child = Command::new(binary("emtrack"))
            .args(["view", "--connect", endpoint, "--vehicle", vehicle])
            .args(["--listen", "127.0.0.1:0", "--seconds", &seconds.to_string()])
            .arg("--summary")
            .arg(summary)
            .stdout(Stdio::piped())
            .spawn()
            .expect("emtrack view starts");
        let stdout = child.stdout.take().expect("piped");
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut line = String::new();
            let _ = BufReader::new(stdout).read_line(&mut line);
            let _ = tx.send(line);
        });
        let mut view = Self { child, port: 0 };
        let line = rx
            .recv_timeout(Duration::from_secs(20))
            .expect("the view names its port");
        view.port = line
            .split("ws://127.0.0.1:")
            .nth(1)
            .and_then(|rest| rest.split_whitespace().next())
            .and_then(|p| p.parse().ok())
            .unwrap_or_else(|| panic!("no port in {line:?}"));
        view
    }

    /// Waits at most `timeout` (looking every `poll`) for the view to exit by itself; its
    /// status, or a panic (at the caller).
    #[track_caller]
    fn wait_exit(&mut self, timeout: Duration, poll: Duration) -> std::process::ExitStatus {
        let end = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().expect("wait") {
                break status;
            }
            assert!(Instant::now() < end, "the view did not stop by itself");
            std::thread::sleep(poll);
        }
    }

    /// Waits (bounded) for the view to exit by itself, which it must do cleanly; its counts.
    fn finish(mut self, summary: &std::path::Path) -> Value {
        let status = self.wait_exit(Duration::from_secs(30), Duration::from_millis(50));
        assert!(status.success(), "emtrack view: {status}");
        let text = std::fs::read_to_string(summary).expect("the view's summary");
        serde_json::from_str(&text).expect("JSON counts")
    }
}

impl Drop for View {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The live view end to end: the demo's gateway on Zenoh, `emtrack view` serving Foxglove's
/// WebSocket protocol, and an independent client (`websockets` + `foxglove-schemas-protobuf`)
/// with an eclipse-zenoh subscriber on the JSON estimates beside it as the reference: every
/// scene update and track point it receives agrees with the JSON estimate of the same stamp,
/// and the image patch is the crop around the flare.
#[test]
fn foxglove_shows_the_live_track_the_view_serves_from_zenoh() {
    emtrack_tests::python();
    let mut demo = Demo::start(16.0);
    let dir = emtrack_tests::TempDir::new("view");
    let summary = dir.path().join("view.json");
    let view = View::start(&demo.public, &demo.vehicle, 9.0, &summary);
    let url = format!("ws://127.0.0.1:{}", view.port);
    let r = python_figures(
        "foxglove_client.py",
        &[
            "--url",
            &url,
            "--connect",
            &demo.public,
            "--vehicle",
            &demo.vehicle,
            "--seconds",
            "4",
        ],
    );
    eprintln!("foxglove client: {r}");
    assert_eq!(r["subprotocol"], "foxglove.sdk.v1", "{r}");
    assert_eq!(r["server_info"]["op"], "serverInfo", "{r}");
    let v = &demo.vehicle;
    for (topic, schema) in [
        (format!("/{v}/target0/scene"), "foxglove.SceneUpdate"),
        (format!("/{v}/target0/track"), "emtrack.Track"),
        (format!("/{v}/cam0/pose"), "foxglove.PoseInFrame"),
        (format!("/{v}/cam0/patch"), "foxglove.RawImage"),
        ("/tf".to_owned(), "foxglove.FrameTransform"),
    ] {
        assert_eq!(r["channels"][&topic]["schemaName"], schema, "{topic}: {r}");
    }
    // 4 s of a 50 Hz track, 20 Hz pose, 2 Hz patches.
    let count = |k: &str| r["counts"][k].as_u64().unwrap_or(0);
    assert!(count("scene") >= 150 && count("track") >= 150, "{r}");
    assert!(count("pose") >= 50 && count("tf") >= 50, "{r}");
    assert!((6..=10).contains(&count("patch")), "{r}");
    // Agreement with the reference, value for value.
    assert_eq!(r["scene_mismatched"], 0, "{r}");
    assert_eq!(r["track_mismatched"], 0, "{r}");
    assert!(r["scene_matched"].as_u64().unwrap_or(0) >= 150, "{r}");
    assert!(r["track_matched"].as_u64().unwrap_or(0) >= 150, "{r}");
    // The error against the simulator's truth (forwarded by the gateway): the JSON estimate
    // minus the JSON truth of the same stamp, value for value. How big it is, and how much of
    // it lies inside ±3σ, is printed, not judged: this window is 3-8 s into the run, where the
    // range is still converging by a different amount each run (the wall clock decides which
    // poses each measurement meets), and 200 consecutive estimates of one run are a few
    // independent draws (consistency is judged by Monte Carlo NEES in emtrack-core; the
    // demo's convergence by the pipeline test).
    let matched = r["error_matched"].as_u64().unwrap_or(0);
    assert!(matched >= 150, "{r}");
    assert_eq!(r["error_mismatched"], 0, "{r}");
    eprintln!(
        "within ±3σ on every axis: {} of {matched}; worst |error| / 3σ per axis: {}; last error {} m",
        r["within_three_sigma"], r["worst_error_to_three_sigma"], r["last_error_norm_m"]
    );
    assert!(r["truth_entities"].as_u64().unwrap_or(0) >= 150, "{r}");
    assert_eq!(
        (&r["tf"]["parent"], &r["tf"]["child"]),
        (&Value::from("map"), &Value::from("cam0_optical_frame")),
        "{r}"
    );
    // The crop: 64 × 64 mono8, the flare at its centre (the crop is cut around the detection
    // of its own frame), brighter than the background.
    let p = &r["patch"];
    assert_eq!(
        (&p["width"], &p["height"], &p["encoding"]),
        (&Value::from(64), &Value::from(64), &Value::from("mono8")),
        "{r}"
    );
    let brightest: Vec<i64> = serde_json::from_value(p["brightest"].clone()).expect("pixel");
    assert!(brightest.iter().all(|&c| (c - 32).abs() <= 1), "{r}");
    assert!(
        p["max"].as_u64() > Some(p["min"].as_u64().unwrap_or(0) + 20),
        "{r}"
    );
    assert_eq!(p["log_time_is_stamp"], true, "{r}");
    // The protocol's old name: refused at the handshake (the crate's server speaks only the
    // renamed protocol), not a hang.
    assert_eq!(r["legacy_name_status"], 400, "{r}");
    let counts = view.finish(&summary);
    eprintln!("view: {counts}");
    // The view counted what it showed, at least what the client received, and nothing
    // malformed came from a real gateway.
    assert!(
        counts["estimates"].as_u64() >= r["counts"]["scene"].as_u64(),
        "{counts}"
    );
    assert!(
        counts["patches"].as_u64() >= r["counts"]["patch"].as_u64(),
        "{counts}"
    );
    assert_eq!(counts["malformed"], 0, "{counts}");
    assert_eq!(counts["clients_max"], 1, "{counts}");
    // Estimates found their frame's truth (the gateway sends it first).
    let (scored, shown) = (
        counts["scored"].as_u64().unwrap_or(0),
        counts["estimates"].as_u64().unwrap_or(0),
    );
    assert!(scored * 100 >= shown * 98, "{counts}");
    let summary = demo.finish();
    let detector_patches = counter(&summary, "detector", "patches");
    let gateway_patches = counter(&summary, "gateway", "patches");
    // 16 s at 2 Hz, by frame stamps; every one the detector cut went out.
    assert!((28..=34).contains(&detector_patches), "{detector_patches}");
    assert_eq!(gateway_patches, detector_patches);
}

/// A ground station is started before its vehicle, and a vehicle's gateway restarts: `emtrack
/// view` started ten seconds before the pipeline says once that it waits, then shows the
/// vehicle's estimates once the gateway is up; with the gateway SIGKILLed and restarted under
/// it, it goes on showing them (Zenoh reconnects and declares its subscribers again).
#[test]
fn the_view_waits_for_the_vehicle_and_rides_through_a_gateway_restart() {
    let slot = pipeline_slot();
    let (config, iso) = demo_config();
    let g = iso.gateway.clone().expect("the demo has a gateway");
    let dir = emtrack_tests::TempDir::new("view-first");
    let summary = dir.path().join("view.json");
    let stderr = dir.path().join("view.err");
    // Killed and reaped if the test ends early, as every view is; its port is not read here
    // (nothing connects to it).
    let mut view = View {
        child: Command::new(binary("emtrack"))
            .args(["view", "--connect", &g.public, "--vehicle", &g.vehicle])
            .args(["--listen", "127.0.0.1:0", "--seconds", "36"])
            .arg("--summary")
            .arg(&summary)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&stderr).expect("stderr file"))
            .spawn()
            .expect("emtrack view starts"),
        port: 0,
    };
    // The ground station up first: the scenario's ten seconds, not a synchronisation.
    std::thread::sleep(Duration::from_secs(10));
    assert!(
        view.child.try_wait().expect("wait").is_none(),
        "the view gave up before the vehicle came: {}",
        std::fs::read_to_string(&stderr).unwrap_or_default()
    );
    let mut run = Pipeline::start(&config, &iso, 20.0);
    run.ready();
    run.seconds(6);
    let gateway = run.pid("gateway").expect("a gateway");
    signal(gateway, Signal::SIGKILL);
    let killed = run
        .wait_exit("gateway", Duration::from_secs(10))
        .expect("the gateway's exit");
    let Event::Exited { counters, .. } = killed else {
        unreachable!("wait_exit returns an exit")
    };
    let first = counters["estimates"];
    run.wait_restart("gateway", Duration::from_secs(10))
        .expect("the gateway restarted");
    let s = run.finish_ok(Duration::from_secs(60));
    drop(slot);
    let exit = view.wait_exit(Duration::from_secs(40), Duration::from_millis(100));
    let said = std::fs::read_to_string(&stderr).unwrap_or_default();
    assert!(exit.success(), "emtrack view: {exit}\n{said}");
    assert_eq!(
        said.matches("waiting for").count(),
        1,
        "the wait is said once:\n{said}"
    );
    let counts: Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).expect("the view's summary"))
            .expect("JSON counts");
    let total = counter(&s, "gateway", "estimates");
    let second = total - first;
    let shown = counts["estimates"].as_u64().expect("estimates");
    eprintln!(
        "gateway: {first} estimates before the kill, {second} after; the view showed {shown}"
    );
    // Nearly all of the first gateway's (the view connected within Zenoh's retry period) and a
    // good part of the second's: more than the first alone can explain.
    assert!(first > 200 && second > 300, "{first} then {second}");
    assert!(shown <= total, "{shown} shown of {total}");
    assert!(
        shown >= first / 2 + second / 2 && shown > first,
        "the view missed the restarted gateway's estimates: {shown} of {first} + {second}"
    );
    assert_eq!(counts["malformed"], 0, "{counts}");
}

/// Samples a view must not show: a short estimate, a pose of the wrong length, a patch whose
/// data does not fill its rows. Published by a Zenoh peer of the test's own (the vehicle's
/// public endpoint refuses every put from peers), beside good ones encoded by hand from the
/// documented layout: the bad ones are counted and dropped, the good ones shown.
#[test]
fn the_view_counts_and_drops_malformed_samples_and_shows_the_good_ones() {
    let python = emtrack_tests::python();
    let port = emtrack_supervisor::harness::free_port().expect("a free port");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let script = r#"
import json, struct, sys, time
import zenoh
endpoint, seconds = sys.argv[1], float(sys.argv[2])
c = zenoh.Config()
c.insert_json5("listen/endpoints", json.dumps([endpoint]))
c.insert_json5("scouting/multicast/enabled", "false")
s = zenoh.open(c)
print("listening", flush=True)
def string(t):
    return struct.pack("<Q", len(t)) + t.encode()
pose = struct.pack("<Q7d", 1000, 1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0)
def patch(data):
    return (struct.pack("<I", 1) + string("crop") + struct.pack("<QQ", 7, 1000) + string("mono8")
            + struct.pack("<IIIII", 4, 2, 10, 20, 1) + struct.pack("<Q", len(data)) + data)
end = time.monotonic() + seconds
while time.monotonic() < end:
    s.put("emtrack/junk/cam0/pose/bincode", pose)
    s.put("emtrack/junk/cam0/patch", patch(bytes(range(8))))
    s.put("emtrack/junk/target0/estimate/bincode", b"\x01\x02\x03")
    s.put("emtrack/junk/cam0/pose/bincode", pose[:10])
    s.put("emtrack/junk/cam0/patch", patch(bytes(7)))
    time.sleep(0.05)   # the publisher's pace, not a synchronisation
s.close()
"#;
    let mut publisher = Command::new(&python)
        .args(["-c", script, &endpoint, "8"])
        .stdout(Stdio::piped())
        .spawn()
        .expect("python runs");
    // The peer says when it listens; the view connects after that.
    let mut lines = BufReader::new(publisher.stdout.take().expect("piped")).lines();
    let first = lines.next().and_then(Result::ok).unwrap_or_default();
    assert_eq!(first, "listening", "the peer did not come up");
    let dir = emtrack_tests::TempDir::new("view-junk");
    let summary = dir.path().join("view.json");
    let counts = View::start(&endpoint, "junk", 3.0, &summary).finish(&summary);
    let _ = publisher.kill();
    let _ = publisher.wait();
    eprintln!("view: {counts}");
    let n = |k: &str| counts[k].as_u64().unwrap_or(0);
    assert!(n("poses") >= 20 && n("patches") >= 20, "{counts}");
    assert_eq!(n("estimates"), 0, "{counts}");
    // Three bad samples a round beside two good ones (the view may join or leave mid-round).
    let good = n("poses") + n("patches");
    let bad = n("malformed");
    assert!(
        bad + 6 >= good * 3 / 2 && bad <= good * 3 / 2 + 6,
        "{counts}"
    );
}

/// ROS 2 sees the track: a subscriber made of PyPI's `eclipse-zenoh` and `rosbags` (no ROS)
/// finds the gateway's node and publisher tokens, decodes the CDR of each topic with rosbags'
/// Jazzy definitions, checks rmw_zenoh's attachment, the type hashes against rosbags' RIHS01, and
/// each `PoseWithCovarianceStamped` against the JSON estimate of the same state.
#[test]
fn ros_2_decodes_the_estimates_from_the_rmw_zenoh_topics() {
    emtrack_tests::python();
    let mut demo = Demo::start(12.0);
    let r = python_figures(
        "ros2_peer.py",
        &[
            "--connect",
            &demo.public,
            "--vehicle",
            &demo.vehicle,
            "--seconds",
            "4",
        ],
    );
    eprintln!("ROS 2 peer: {r}");
    // 4 s at 50 Hz: every pose the peer got equals an estimate it got.
    let poses = r["topics"]["pose"]["samples"].as_u64().expect("poses");
    assert!(poses >= 150, "{r}");
    assert!(
        r["matched"].as_u64().expect("matched") as f64 >= 0.95 * poses as f64,
        "{r}"
    );
    assert!(
        r["topics"]["cmd_vel"]["samples"].as_u64().expect("cmd_vel") >= 100,
        "{r}"
    );
    assert!(
        r["topics"]["diagnostics"]["samples"]
            .as_u64()
            .expect("diagnostics")
            >= 3,
        "{r}"
    );
    // The sensor pose goes to /tf at the gateway's pose rate (20 Hz).
    assert!(r["tf_matched"].as_u64().expect("tf") >= 50, "{r}");
    assert_eq!(r["tokens"]["nodes"][0], "/emtrack/gateway", "{r}");
    let s = demo.finish();
    let gateway = |c: &str| counter(&s, "gateway", c);
    // Every estimate the gateway forwarded went out on ROS 2, or had no state to put there.
    assert_eq!(
        gateway("ros2_estimates") + gateway("ros2_no_state"),
        gateway("estimates"),
        "{}",
        s["counters"]["gateway"]
    );
    assert!(gateway("ros2_estimates") > 0);
    assert!(gateway("ros2_transforms") > 0);
    assert_eq!(gateway("puts_failed"), 0);
}

/// The vehicle's pose from a ROS 2 motion-capture topic: a Python publisher (rosbags' CDR,
/// eclipse-zenoh, rmw_zenoh's key and attachment) streams the demo's scripted camera path as
/// `PoseStamped` at 200 Hz with system-clock stamps; the vehicle (`source = "ros2"`) maps them
/// to CLOCK_MONOTONIC and the pipeline tracks from them. The samples it must refuse (a wrong
/// type hash, no attachment, truncated CDR) are refused and counted, each kind exactly.
#[test]
fn the_pipeline_tracks_from_a_ros_2_pose_stream() {
    emtrack_tests::python();
    let dir = emtrack_tests::TempDir::new("ros2-mocap");
    let port = emtrack_tests::harness::free_port().expect("a free port");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    // The camera path the demo's vehicle would fly, as the mocap would see it (the camera's
    // optical frame, `frame = "sensor"`), 200 Hz for 12 s.
    let (demo, _) = demo_config();
    let mut demo = demo;
    let script: emtrack_sim::ScriptConfig =
        process(&mut demo, "vehicle")["config"]["source"]["script"]
            .clone()
            .try_into()
            .expect("the demo's script");
    let path = emtrack_sim::ScriptedSensor::new(&script).expect("the script");
    let mut csv = String::from("#t_s,px,py,pz,qx,qy,qz,qw\n");
    for k in 0..2400 {
        let t = f64::from(k) * 0.005;
        let (p, q) = path.pose_at(t).expect("a pose");
        let c = q.coords;
        csv.push_str(&format!(
            "{t},{},{},{},{},{},{},{}\n",
            p[0], p[1], p[2], c[0], c[1], c[2], c[3]
        ));
    }
    let poses = dir.path().join("poses.csv");
    std::fs::write(&poses, csv).expect("poses");

    let listen = endpoint.clone();
    let mut demo = Demo::start_with(40.0, move |config, _, _| {
        let vehicle = process(config, "vehicle")["config"]
            .as_table_mut()
            .expect("config");
        let source: toml::Table = toml::from_str(&format!(
            r#"[ros2]
topic = "/mocap/cam0/pose"
frame = "sensor"
frame_id = "world"
[ros2.zenoh.set]
mode = '"peer"'
"listen/endpoints" = '["{listen}"]'
"scouting/multicast/enabled" = "false""#
        ))
        .expect("valid");
        vehicle.insert("source".into(), source.into());
    });
    let sent = python_figures(
        "ros2_mocap.py",
        &[
            "--connect",
            &endpoint,
            "--poses",
            &poses.display().to_string(),
            "--bad",
            "3",
        ],
    );
    demo.run.interrupt();
    let s = demo.finish();
    let vehicle = |c: &str| counter(&s, "vehicle", c);
    eprintln!("sent {sent}; vehicle {}", s["counters"]["vehicle"]);
    assert_eq!(sent["good"], 2400, "{sent}");
    assert_eq!(vehicle("poses"), 2400, "every good pose published");
    assert_eq!(vehicle("ros2_refused_type_hash"), 3);
    assert_eq!(vehicle("ros2_refused_attachment"), 3);
    assert_eq!(vehicle("ros2_refused_cdr"), 3);
    assert_eq!(vehicle("ros2_samples"), 2400 + 9);
    for c in ["stale", "backwards", "invalid", "frame_id"] {
        assert_eq!(vehicle(&format!("ros2_refused_{c}")), 0, "{c}");
    }
    assert_eq!(vehicle("ros2_queue_full"), 0);
    let error = s["final_position_error_m"].as_f64().expect("error");
    assert!(
        error < emtrack_tests::CLEAN_RUN_ERROR_M,
        "final error {error} m tracking from the ROS 2 poses"
    );
}
