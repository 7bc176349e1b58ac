//! The run configuration `emtrack run <config.toml>` reads (see `config/demo.toml`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::Deserialize;

use crate::scheduling::{Policy, Scheduling};

/// `[run]`: how the launcher runs the pipeline.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSection {
    /// Root of every service name.
    pub namespace: String,
    /// iceoryx2 file prefix of the run; `auto` makes a unique one (`emtrack_<pid>_`).
    pub iceoryx2_prefix: String,
    /// Sensor the launcher scores (its measurements and truth).
    pub sensor: String,
    /// The camera process: its counters are the frames the run sent (`docs/accounting.md`).
    pub camera: String,
    /// The front end (detector) process whose counters the frame accounting reconciles.
    pub detector: String,
    /// The estimator process whose counters the frame accounting reconciles.
    pub estimator: String,
    /// Target the launcher scores (its estimates).
    pub target: String,
    /// Stop after this many seconds (the `--duration` flag overrides); none runs until a signal.
    pub duration_s: Option<f64>,
    /// How long a process may take to report ready, s.
    pub ready_timeout_s: f64,
    /// How long a process may take to exit after SIGTERM before it is killed, s.
    pub stop_timeout_s: f64,
    /// Delay before restarting a crashed process, doubled per crash in a row, ms.
    pub restart_backoff_ms: u64,
    /// Ceiling of that delay, ms.
    pub restart_backoff_max_ms: u64,
    /// A process that stayed up this long has its backoff reset, s.
    pub restart_reset_s: f64,
    /// Print a progress line every second.
    pub progress: bool,
    /// Working directory of the processes, where relative paths of their configs (camera.yaml,
    /// zenoh/…) resolve; relative to this file. Default: this file's directory. Lets a
    /// generated config (e.g. `emtrack bench`'s, in a temp dir) use the files beside another.
    pub working_dir: Option<PathBuf>,
    /// A ready process that publishes no status for this long is hung (SIGSTOPped, deadlocked,
    /// stuck in one computation): the launcher SIGKILLs and restarts it, and counts it in the
    /// summary's `hangs`. Processes report every second; 0 turns the watchdog off. Processes
    /// with `ready = "started"` (no status service) are not watched.
    pub hang_timeout_s: f64,
    /// A process restarted more often than this in one run makes the run unhealthy (`emtrack
    /// run` then exits non-zero); it is still restarted.
    pub max_restarts: u32,
    /// A scheduling setting of a process (`sched`, `priority`, `cpu_affinity`, `lock_memory`)
    /// that the system refuses stops the run from starting, instead of a warning and the
    /// process at normal priority.
    pub require_scheduling: bool,
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            namespace: "emtrack".into(),
            iceoryx2_prefix: "auto".into(),
            sensor: "cam0".into(),
            camera: "camera".into(),
            detector: "detector".into(),
            estimator: "estimator".into(),
            target: "target0".into(),
            duration_s: None,
            ready_timeout_s: 10.0,
            stop_timeout_s: 5.0,
            restart_backoff_ms: 200,
            restart_backoff_max_ms: 5000,
            restart_reset_s: 10.0,
            progress: true,
            working_dir: None,
            hang_timeout_s: 5.0,
            max_restarts: 3,
            require_scheduling: false,
        }
    }
}

/// When a process counts as ready.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Readiness {
    /// When it publishes `READY` on `<ns>/<name>/status` (every emtrack service does).
    #[default]
    Status,
    /// As soon as it is started (for executables that publish no status).
    Started,
}

/// `[[process]]`: one process of the pipeline.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessSpec {
    /// Process name: its status service is `<ns>/<name>/status`.
    pub name: String,
    /// Executable: a name without `/` is looked up next to the `emtrack` binary, then on
    /// `PATH`; one with a `/` is a path relative to the run config's directory. It is started
    /// as `EXECUTABLE ARGS... --config FILE --name NAME` (see [`ProcessSpec::args`]).
    pub executable: String,
    /// Extra arguments, before the `--config FILE --name NAME` the launcher appends (`FILE`
    /// holds this process's `config` table plus the `[bus]` table).
    #[serde(default)]
    pub args: Vec<String>,
    /// Readiness signal.
    #[serde(default)]
    pub ready: Readiness,
    /// Restart the process when it exits unexpectedly.
    #[serde(default = "yes")]
    pub restart: bool,
    /// An exit of this process while the run is running ends the run, as the end of
    /// `run.duration_s` would: the ordered stop begins (and a failed exit makes the run
    /// unhealthy). For a process whose work has an end, such as a replay's camera at the end
    /// of its recording; `restart` does not apply.
    #[serde(default)]
    pub ends_run: bool,
    /// Scheduling niceness, 0 (default) to 19: a process that serves the outside (the gateway)
    /// runs nicer than the hot path, so a flood of remote queries it has to refuse takes CPU
    /// from nothing but itself when the cores are contended.
    #[serde(default)]
    pub nice: u8,
    /// Scheduling policy: `other` (default, the fair scheduler), `fifo` or `rr` (real-time:
    /// ahead of every `other` thread whatever its load; needs `priority`, and CAP_SYS_NICE or
    /// RLIMIT_RTPRIO, docs/deployment.md). Given before the process runs, again at each
    /// restart; a refusal is a warning and the process runs under `other` (see
    /// `run.require_scheduling`).
    #[serde(default)]
    pub sched: Policy,
    /// Real-time priority 1 (lowest) to 99 of `fifo` and `rr`; not for `other`.
    #[serde(default)]
    pub priority: Option<u8>,
    /// Cores the process may run on (e.g. `[1]`); empty (default): any.
    #[serde(default)]
    pub cpu_affinity: Vec<usize>,
    /// Lock every page of the process in RAM once it is ready (`mlockall`), so that no page
    /// fault or swap-in stalls a frame; needs CAP_IPC_LOCK or an unlimited RLIMIT_MEMLOCK.
    #[serde(default)]
    pub lock_memory: bool,
    /// The process's own configuration; the launcher adds the `[bus]` table and hands it over
    /// as a file.
    #[serde(default)]
    pub config: toml::Table,
}

fn yes() -> bool {
    true
}

impl ProcessSpec {
    /// What the process asks of the scheduler.
    pub fn scheduling(&self) -> Scheduling {
        Scheduling {
            policy: self.sched,
            priority: self.priority.unwrap_or(0),
            nice: self.nice,
            cpus: self.cpu_affinity.clone(),
            lock_memory: self.lock_memory,
        }
    }

    /// Checks the scheduling settings against each other and this machine's cores.
    fn check_scheduling(&self) -> std::result::Result<(), String> {
        match (self.sched.realtime(), self.priority) {
            (true, None) => {
                return Err(format!(
                    "`sched = \"{}\"` needs a `priority` (1 to 99)",
                    self.sched.name()
                ));
            }
            (true, Some(p)) if !(1..=99).contains(&p) => {
                return Err(format!("`priority` must be 1 to 99, got {p}"));
            }
            (false, Some(_)) => {
                return Err(
                    "`priority` is for `sched = \"fifo\"` or `\"rr\"`; under `other` use `nice`"
                        .into(),
                );
            }
            _ => {}
        }
        let online = online_cpus();
        if let Some(cpu) = self.cpu_affinity.iter().find(|c| !online.contains(c)) {
            return Err(format!(
                "`cpu_affinity` names core {cpu}; this machine's online cores are {online:?}"
            ));
        }
        Ok(())
    }
}

/// The online cores (`/sys/devices/system/cpu/online`, e.g. `0-1`).
fn online_cpus() -> Vec<usize> {
    std::fs::read_to_string("/sys/devices/system/cpu/online")
        .ok()
        .and_then(|l| crate::scheduling::parse_cpu_list(l.trim()))
        .unwrap_or_else(|| {
            (0..std::thread::available_parallelism().map_or(1, |n| n.get())).collect()
        })
}

/// The whole run configuration.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// `[run]`.
    #[serde(default)]
    pub run: RunSection,
    /// The processes, started in this order (consumers before producers) and stopped in the
    /// reverse order.
    #[serde(default, rename = "process")]
    pub processes: Vec<ProcessSpec>,
    /// Directory of the config file: the working directory of every process.
    #[serde(skip)]
    pub dir: PathBuf,
    /// The config file itself (handed to processes as `EMTRACK_RUN_CONFIG`, which the gateway
    /// serves to remote peers).
    #[serde(skip)]
    pub path: PathBuf,
    /// Its text, as read (for checks that point at a line of it).
    #[serde(skip)]
    pub text: String,
    /// Environment variables every process is started with, beside the launcher's own (the
    /// launcher's choice of log level for them, say); not part of the file.
    #[serde(skip)]
    pub env: Vec<(String, String)>,
}

impl RunConfig {
    /// Reads and checks a run configuration.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading run config {}", path.display()))?;
        Self::parse(text, path)
    }

    /// Checks the run configuration `text` as if read from `path`: relative paths resolve
    /// against `path`'s directory, which must exist; the file itself need not (a recording's
    /// copy of the config it was flown with).
    pub fn parse(text: String, path: &Path) -> Result<Self> {
        let mut config: RunConfig = toml::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}: {}", path.display(), e.to_string().trim_end()))?;
        let dir = path.parent().unwrap_or(Path::new("."));
        config.dir = std::fs::canonicalize(if dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            dir
        })
        .with_context(|| format!("resolving the directory of {}", path.display()))?;
        if let Some(working) = &config.run.working_dir {
            let joined = config.dir.join(working);
            config.dir = std::fs::canonicalize(&joined).with_context(|| {
                format!(
                    "{}: `run.working_dir` {} does not exist",
                    path.display(),
                    joined.display()
                )
            })?;
        }
        config.path = std::fs::canonicalize(path)
            .or_else(|_| std::path::absolute(path))
            .with_context(|| format!("resolving {}", path.display()))?;
        config.text = text;
        if config.processes.is_empty() {
            bail!("{}: no [[process]] to run", path.display());
        }
        let mut seen = std::collections::HashSet::new();
        for p in &config.processes {
            if p.name.is_empty()
                || !p
                    .name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
            {
                bail!(
                    "{}: process name `{}` must be ASCII letters, digits, - or _",
                    path.display(),
                    p.name
                );
            }
            if p.nice > 19 {
                bail!(
                    "{}: process `{}`: `nice` must be 0 to 19, got {}",
                    path.display(),
                    p.name,
                    p.nice
                );
            }
            if let Err(why) = p.check_scheduling() {
                bail!("{}: process `{}`: {why}", path.display(), p.name);
            }
            if !seen.insert(p.name.clone()) {
                bail!("{}: process `{}` is listed twice", path.display(), p.name);
            }
            if p.config.contains_key("bus") {
                bail!(
                    "{}: process `{}`: [process.config.bus] is set by the launcher from [run]",
                    path.display(),
                    p.name
                );
            }
        }
        let r = &config.run;
        // Processes start in order: a consumer listed after its producer would miss what the
        // producer sent before it listened, uncounted (the accounting assumes this order).
        let at = |name: &str| config.processes.iter().position(|p| p.name == name);
        for (consumer, producer) in [(&r.detector, &r.camera), (&r.estimator, &r.detector)] {
            if let (Some(c), Some(p)) = (at(consumer), at(producer))
                && c > p
            {
                bail!(
                    "{}: process `{consumer}` must come before `{producer}`: processes start in \
                     order, consumers first, so that nothing is sent before it is listened for",
                    path.display()
                );
            }
        }
        if !(r.hang_timeout_s.is_finite() && r.hang_timeout_s >= 0.0) {
            bail!(
                "{}: `run.hang_timeout_s` must be >= 0 (0 turns the watchdog off), got {}",
                path.display(),
                r.hang_timeout_s
            );
        }
        for (key, v) in [
            ("run.ready_timeout_s", r.ready_timeout_s),
            ("run.stop_timeout_s", r.stop_timeout_s),
            ("run.restart_reset_s", r.restart_reset_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                bail!("{}: `{key}` must be > 0, got {v}", path.display());
            }
        }
        if let Some(d) = r.duration_s
            && !(d.is_finite() && d > 0.0)
        {
            bail!("{}: `run.duration_s` must be > 0, got {d}", path.display());
        }
        Ok(config)
    }

    /// Resolves a process's executable (see [`ProcessSpec::executable`]).
    pub fn executable(&self, spec: &ProcessSpec) -> PathBuf {
        if spec.executable.contains('/') {
            return self.dir.join(&spec.executable);
        }
        if let Some(beside) = std::env::current_exe()
            .ok()
            .and_then(|exe| exe.parent().map(|d| d.join(&spec.executable)))
            .filter(|p| p.is_file())
        {
            return beside;
        }
        PathBuf::from(&spec.executable)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(process: &str) -> Result<RunConfig> {
        let text =
            format!("[[process]]\nname = \"camera\"\nexecutable = \"emtrack-camera\"\n{process}");
        RunConfig::parse(text, &std::env::temp_dir().join("run.toml"))
    }

    fn refused(process: &str) -> String {
        format!("{:#}", parse(process).expect_err("refused"))
    }

    #[test]
    fn scheduling_settings_are_checked_against_each_other_and_the_machine() {
        let ok = parse("sched = \"fifo\"\npriority = 46\nlock_memory = true\ncpu_affinity = [0]\n")
            .expect("valid");
        let s = ok.processes[0].scheduling();
        assert_eq!(
            (s.policy, s.priority, s.lock_memory, s.cpus),
            (Policy::Fifo, 46, true, vec![0])
        );
        assert_eq!(
            parse("").expect("valid").processes[0].scheduling(),
            Scheduling::default()
        );
        let e = refused("sched = \"fifo\"\n");
        assert!(
            e.contains("process `camera`: `sched = \"fifo\"` needs a `priority`"),
            "{e}"
        );
        assert!(refused("sched = \"rr\"\npriority = 0\n").contains("1 to 99, got 0"));
        assert!(refused("sched = \"fifo\"\npriority = 100\n").contains("1 to 99, got 100"));
        assert!(refused("priority = 10\n").contains("under `other` use `nice`"));
        assert!(refused("cpu_affinity = [4096]\n").contains("names core 4096"));
        let e = refused("sched = \"deadline\"\n");
        assert!(
            e.contains("unknown variant `deadline`") && e.contains("fifo"),
            "{e}"
        );
    }
}
