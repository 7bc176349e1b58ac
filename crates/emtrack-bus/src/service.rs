//! The one skeleton every emtrack service runs on: a [`Service`] says what it is made of (its
//! configuration, its ports, its sources, what it does on a wake, what it counts), and
//! [`serve`] does the rest the same way for all of them — the command line, logging, loading
//! and checking the configuration, the node, the status reporter and its counter board,
//! readiness, the WaitSet loop, the 1 Hz heartbeat, the last drain and the final counters.
//!
//! ```no_run
//! use std::path::Path;
//! use emtrack_bus::event_loop::{Flow, Wake};
//! use emtrack_bus::service::{Context, Service, Sources, serve};
//! use emtrack_bus::{BusConfig, StatusReporter};
//!
//! #[derive(serde::Deserialize)]
//! struct Config {
//!     #[serde(default)]
//!     bus: BusConfig,
//! }
//!
//! /// A service with no input: it only reports.
//! struct Idle;
//!
//! impl Service for Idle {
//!     type Config = Config;
//!     type Ports = ();
//!     type Key = ();
//!     const NAME: &'static str = "idle";
//!     const ABOUT: &'static str = "a service that only reports";
//!     fn bus(config: &Config) -> &BusConfig {
//!         &config.bus
//!     }
//!     fn check(_: &Config, _: &Path) -> anyhow::Result<()> {
//!         Ok(())
//!     }
//!     fn open(_: Config, _: &Context<'_>) -> anyhow::Result<((), Self)> {
//!         Ok(((), Idle))
//!     }
//!     fn sources<'p>(_: &'p (), _: &mut Sources<'_, 'p, ()>) -> emtrack_bus::Result<()> {
//!         Ok(())
//!     }
//!     fn wake(&mut self, _: &(), _: Wake<()>, _: &StatusReporter) -> anyhow::Result<Flow> {
//!         Ok(Flow::Continue)
//!     }
//!     fn counters(&self) -> Vec<(&'static str, u64)> {
//!         Vec::new()
//!     }
//! }
//!
//! fn main() -> std::process::ExitCode {
//!     serve::<Idle>()
//! }
//! ```
//!
//! **Checking before running.** `SERVICE --check --config FILE` loads and checks `FILE` as the
//! service would, and exits 0, or 1 with what is wrong. With `--process NAME`, `FILE` is a run
//! config and the table checked is that process's `[process.config]`, deserialized straight from
//! the user's text, so each problem is reported at its line (`FILE:LINE: process `NAME`,
//! [TABLE]: …`): this is how `emtrack run --check` checks every service's table without
//! linking any service.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context as _;
use clap::Parser;
use emtrack_msgs::process_state;
use iceoryx2::node::Node;
use serde::de::DeserializeOwned;
use toml::Spanned;
use toml::de::{DeTable, DeValue, ValueDeserializer};

use crate::config::{BusConfig, init_logging, load_config};
use crate::event_loop::{Doorbell, EventLoop, Flow, Wake};
use crate::names::Names;
use crate::node::create_node;
use crate::status::StatusReporter;
use crate::{Ipc, Result};

/// Command line of every emtrack service.
#[derive(Debug, Clone, Parser)]
pub struct ServiceArgs {
    /// TOML configuration of this process (`emtrack run` writes one per process; see the
    /// service's section in services/README.md for its keys).
    #[arg(long)]
    pub config: PathBuf,
    /// Process name: it names the status service `<namespace>/<name>/status` and tags the logs.
    #[arg(long)]
    pub name: Option<String>,
    /// Only check the configuration as the service would use it (relative paths against the
    /// working directory), then exit: 0 if it can run, 1 with what is wrong.
    #[arg(long)]
    pub check: bool,
    /// With `--check`: `--config` is a run config (`emtrack run`'s), and the table checked is
    /// the `[process.config]` of its process NAME; problems are reported at their lines.
    #[arg(long, requires = "check", value_name = "NAME")]
    pub process: Option<String>,
}

/// What [`serve`] has made before it opens a service's ports.
#[derive(Debug)]
pub struct Context<'a> {
    /// The process's iceoryx2 node.
    pub node: &'a Node<Ipc>,
    /// The service names of its bus.
    pub names: &'a Names,
    /// The process's name.
    pub name: &'a str,
    /// Its configuration file (a service that publishes the run's configuration reads it).
    pub config_path: &'a Path,
    /// Which restart of this process within its run this incarnation is (0: the first start):
    /// a consumer's first incarnation counts its producer's items from 0 as sent to it.
    pub restart: u64,
}

/// A key of the loop [`serve`] runs: one of the service's, or the heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopKey<K> {
    /// A source the service registered.
    Service(K),
    /// The 1 Hz status report.
    Heartbeat,
}

/// Where a service registers its sources (inputs, deadlines, doorbells, ticks) under its own
/// keys.
pub struct Sources<'l, 'p, K> {
    events: &'l mut EventLoop<'p, LoopKey<K>>,
}

impl<'p, K: Copy> Sources<'_, 'p, K> {
    /// Wakes with [`Wake::Input`] when `listener` is notified.
    pub fn input(&mut self, key: K, listener: &'p iceoryx2::port::listener::Listener<Ipc>) {
        self.events.input(LoopKey::Service(key), listener);
    }

    /// Like [`Sources::input`], and wakes with [`Wake::Silent`] when nothing arrived for
    /// `deadline`.
    pub fn input_with_deadline(
        &mut self,
        key: K,
        listener: &'p iceoryx2::port::listener::Listener<Ipc>,
        deadline: Duration,
    ) {
        self.events
            .input_with_deadline(LoopKey::Service(key), listener, deadline);
    }

    /// Wakes with [`Wake::Input`] when `doorbell` is rung.
    pub fn doorbell(&mut self, key: K, doorbell: Doorbell) {
        self.events.doorbell(LoopKey::Service(key), doorbell);
    }

    /// Wakes with [`Wake::Tick`] every `period`.
    pub fn tick(&mut self, key: K, period: Duration) -> Result<()> {
        self.events.tick(LoopKey::Service(key), period).map(|_| ())
    }
}

/// An emtrack service: what it is made of. [`serve`] runs it.
///
/// The ports (`Ports`) and the state (`Self`) are apart because the loop borrows the ports'
/// listeners for as long as it runs, while every wake changes the state.
pub trait Service: Sized {
    /// Its configuration file.
    type Config: DeserializeOwned;
    /// Its iceoryx2 ports (and whatever else its sources are borrowed from).
    type Ports;
    /// The keys its sources are registered under.
    type Key: Copy + Eq + std::fmt::Debug;
    /// Its default process name (`--name` overrides it).
    const NAME: &'static str;
    /// Its `--help` line.
    const ABOUT: &'static str;

    /// The bus the configuration names.
    fn bus(config: &Self::Config) -> &BusConfig;

    /// Checks what can be checked before anything is opened, relative paths against `dir`
    /// (for `--check`, and before every start).
    fn check(config: &Self::Config, dir: &Path) -> anyhow::Result<()>;

    /// Opens the ports and makes the state.
    fn open(config: Self::Config, cx: &Context<'_>) -> anyhow::Result<(Self::Ports, Self)>;

    /// Registers the sources the loop waits on.
    fn sources<'p>(ports: &'p Self::Ports, sources: &mut Sources<'_, 'p, Self::Key>) -> Result<()>;

    /// Handles one wake; `status` records the counters on the board (count before the effect:
    /// a kill in between is then a loss the launcher attributes to the kill). An error ends the
    /// process with exit code 1 (after [`Service::counters`] are reported stopped).
    fn wake(
        &mut self,
        ports: &Self::Ports,
        wake: Wake<Self::Key>,
        status: &StatusReporter,
    ) -> anyhow::Result<Flow>;

    /// Everything it counts, under the board names (`emtrack_msgs::counters`).
    fn counters(&self) -> Vec<(&'static str, u64)>;

    /// Whether it is degraded (running, but not doing its whole work: an input silent, a
    /// file that failed); the heartbeat reports it as [`process_state::DEGRADED`], else
    /// [`process_state::READY`]. A bool, so that the mapping to the state is made once, here.
    fn degraded(&self) -> bool {
        false
    }

    /// The last work on the way out of the loop (what producers sent before they stopped,
    /// a file's footer), called however the loop ended; `failed`: it ended on an error of
    /// [`Service::wake`], which is the one the process exits with.
    fn finish(
        &mut self,
        _ports: &Self::Ports,
        _status: &StatusReporter,
        _failed: bool,
    ) -> anyhow::Result<()> {
        Ok(())
    }
}

/// Parses a service's command line (`--help` from [`Service::ABOUT`]).
pub fn parse_args<S: Service>() -> ServiceArgs {
    let command = <ServiceArgs as clap::CommandFactory>::command()
        .name(S::NAME)
        .about(S::ABOUT);
    let matches = command.get_matches();
    match <ServiceArgs as clap::FromArgMatches>::from_arg_matches(&matches) {
        Ok(a) => a,
        Err(e) => e.exit(),
    }
}

/// The `main` of a service: parses the command line, then checks (`--check`) or runs `S`; an
/// error is logged with its whole chain and ends the process with exit code 1.
pub fn serve<S: Service>() -> ExitCode {
    serve_args::<S>(parse_args::<S>())
}

/// [`serve`] with the command line already parsed (for a process that picks its service by
/// its configuration, as the planner does).
pub fn serve_args<S: Service>(args: ServiceArgs) -> ExitCode {
    if args.check {
        return check_main::<S>(&args);
    }
    let name = args.name.clone().unwrap_or_else(|| S::NAME.to_owned());
    init_logging(&name);
    exit_code(run::<S>(&args.config, &name))
}

/// Exit code 0, or 1 with the error's chain logged.
pub fn exit_code(result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Runs `S` with the configuration at `config_path` as process `name`, until SIGINT/SIGTERM or
/// until the service stops.
pub fn run<S: Service>(config_path: &Path, name: &str) -> anyhow::Result<()> {
    let config: S::Config = load_config(config_path)?;
    S::check(&config, Path::new(".")).with_context(|| config_path.display().to_string())?;
    let bus = S::bus(&config).clone();
    let names = Names::new(&bus.namespace);
    let node = create_node(&bus, name)?;
    let status = StatusReporter::open(&node, &names, name)?;
    let cx = Context {
        node: &node,
        names: &names,
        name,
        config_path,
        restart: status.restart(),
    };
    let (ports, mut service) = S::open(config, &cx)?;
    status.ready(service.counters())?;
    let mut events = EventLoop::new();
    S::sources(
        &ports,
        &mut Sources {
            events: &mut events,
        },
    )?;
    events.tick(LoopKey::Heartbeat, Duration::from_secs(1))?;
    let mut failure = None;
    events.run(|wake| {
        let wake = match wake {
            Wake::Tick(LoopKey::Heartbeat) => {
                let state = if service.degraded() {
                    process_state::DEGRADED
                } else {
                    process_state::READY
                };
                status.heartbeat(state, service.counters());
                return Flow::Continue;
            }
            Wake::Input(LoopKey::Service(k)) => Wake::Input(k),
            Wake::Silent(LoopKey::Service(k)) => Wake::Silent(k),
            Wake::Tick(LoopKey::Service(k)) => Wake::Tick(k),
            Wake::ChildExited(LoopKey::Service(k)) => Wake::ChildExited(k),
            // Only the heartbeat is registered under the driver's own key, and only as a tick.
            Wake::Input(LoopKey::Heartbeat)
            | Wake::Silent(LoopKey::Heartbeat)
            | Wake::ChildExited(LoopKey::Heartbeat) => return Flow::Continue,
        };
        match service.wake(&ports, wake, &status) {
            Ok(flow) => flow,
            Err(e) => {
                failure = Some(e);
                Flow::Stop
            }
        }
    })?;
    match (service.finish(&ports, &status, failure.is_some()), &failure) {
        (Err(e), None) => failure = Some(e),
        (Err(e), Some(_)) => tracing::warn!("on the way out: {e:#}"),
        (Ok(()), _) => {}
    }
    status.stopped(service.counters())?;
    failure.map_or(Ok(()), Err)
}

/// `--check`: exit 0 when the configuration checks, 1 with every problem on stderr.
fn check_main<S: Service>(args: &ServiceArgs) -> ExitCode {
    let problems = match &args.process {
        Some(process) => check_in_run_config::<S>(&args.config, process),
        None => match load_config::<S::Config>(&args.config) {
            Ok(config) => S::check(&config, Path::new("."))
                .err()
                .map(|e| vec![format!("{}: {e:#}", args.config.display())])
                .unwrap_or_default(),
            Err(e) => vec![e.to_string()],
        },
    };
    for p in &problems {
        eprintln!("{p}");
    }
    if problems.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}

/// The 1-based line of byte `offset` of `text`.
fn line_of(text: &str, offset: usize) -> usize {
    text.as_bytes()[..offset.min(text.len())]
        .iter()
        .filter(|b| **b == b'\n')
        .count()
        + 1
}

/// The dotted path of the table under `value` (at `path`) that holds what `span` points at: one
/// of its keys or values. A table written as a `[header]` section has no span around its
/// contents, so the search goes by the keys and values themselves.
fn table_at(value: &Spanned<DeValue<'_>>, path: &str, span: &Range<usize>) -> Option<String> {
    let table = value.get_ref().as_table()?;
    let within = |r: Range<usize>| r.start <= span.start && span.end <= r.end;
    for (key, v) in table.iter() {
        if v.get_ref().is_table() {
            if let Some(found) = table_at(v, &format!("{path}.{}", key.get_ref()), span) {
                return Some(found);
            }
        } else if within(key.span()) || within(v.span()) {
            return Some(path.to_owned());
        }
    }
    None
}

/// The problems of process `process`'s `[process.config]` table in the run config `file`, each
/// as `FILE:LINE: process `NAME`, [TABLE]: MESSAGE`.
pub fn check_in_run_config<S: Service>(file: &Path, process: &str) -> Vec<String> {
    let at = |line: Option<usize>, table: &str, message: &str| {
        let place = line.map_or_else(
            || file.display().to_string(),
            |l| format!("{}:{l}", file.display()),
        );
        format!("{place}: process `{process}`, [{table}]: {message}")
    };
    let text = match std::fs::read_to_string(file) {
        Ok(t) => t,
        Err(e) => return vec![format!("{}: {e}", file.display())],
    };
    let doc = match DeTable::parse(&text) {
        Ok(d) => d,
        Err(e) => {
            return vec![at(
                e.span().map(|s| line_of(&text, s.start)),
                "-",
                e.message().trim_end(),
            )];
        }
    };
    let entry = doc
        .get_ref()
        .get("process")
        .and_then(|p| p.get_ref().as_array())
        .and_then(|a| {
            a.iter().find(|p| {
                p.get_ref()
                    .as_table()
                    .and_then(|t| t.get("name"))
                    .and_then(|n| n.get_ref().as_str())
                    == Some(process)
            })
        });
    let Some(entry) = entry else {
        return vec![at(None, "process", "no [[process]] of that name")];
    };
    let table = entry
        .get_ref()
        .as_table()
        .and_then(|t| t.get("config"))
        .cloned()
        .unwrap_or_else(|| Spanned::new(entry.span(), DeValue::Table(DeTable::new())));
    let whole = table.span();
    let (span, message) = match <S::Config as serde::Deserialize>::deserialize(
        ValueDeserializer::from(table.clone()),
    ) {
        Ok(config) => match S::check(&config, Path::new(".")) {
            Ok(()) => return Vec::new(),
            Err(e) => (None, format!("{e:#}")),
        },
        Err(e) => (e.span(), e.message().trim_end().to_owned()),
    };
    let span = span.unwrap_or(whole);
    let table_name =
        table_at(&table, "process.config", &span).unwrap_or_else(|| "process.config".to_owned());
    vec![at(Some(line_of(&text, span.start)), &table_name, &message)]
}
