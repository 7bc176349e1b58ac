//! emtrack's launcher, as a library: what `emtrack run`, `emtrack replay`, `emtrack bench` and
//! the test suite share.
//!
//! - [`check`]: every process's table checked by its own service before anything starts
//!   (`SERVICE --check`), errors at the line of the user's file; the services it knows are
//!   the [`registry`].
//! - [`execute`]: the run under supervision (`emtrack_supervisor`), its event loop, the
//!   processes' config files and log level, and the clean-up of the run's iceoryx2 files.
//! - [`accounting`]: every frame the camera sent reconciled from the processes' own typed
//!   counts (`emtrack_msgs::counters`), kills included.
//! - [`score`]: the estimates against a simulated run's truth, the progress lines, resumption
//!   after restarts; [`pursuit`]: how close a pursuit came.
//! - [`summary`]: the run's summary (the JSON of `--summary FILE`) and its closing lines.
//! - [`recorder`]: the flight recorder `--record` adds; [`replay`]: a recorded flight through
//!   the real detector and estimator again.
//!
//! The launcher links no service crate: it starts them as processes and asks them.

#![forbid(unsafe_code)]

pub mod accounting;
pub mod check;
pub mod execute;
pub mod pursuit;
pub mod recorder;
pub mod registry;
pub mod replay;
pub mod score;
pub mod summary;
pub mod tracks;

/// Prints `e` as one JSON line on stdout (`--events`): the run's events (`execute`) and its
/// summary (`summary`) both, so it sits above the two and neither imports the other.
pub(crate) fn emit_json(e: &emtrack_supervisor::Event) {
    // An event that does not serialize prints nothing.
    if let Ok(line) = serde_json::to_string(e) {
        print_line(&line);
    }
}

/// Prints `line` on stdout and flushes it, for a reader following the run line by line (the
/// JSON events and the human ones alike). A closed stdout (the reader went away) is ignored:
/// it must not stop the supervision.
pub(crate) fn print_line(line: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}").and_then(|()| out.flush());
}

/// A file in the temp directory, removed when dropped: the run-config copies and tables
/// `check` hands the services, and the recording a replay keeps only for its comparison.
pub(crate) struct TempFile(pub(crate) std::path::PathBuf);

impl TempFile {
    /// Writes `text` to a file of its own named after `name` (unique within the process).
    pub(crate) fn write(name: &str, text: &str) -> anyhow::Result<Self> {
        use anyhow::Context;
        static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let path =
            std::env::temp_dir().join(format!("emtrack-check-{}-{n}-{name}", std::process::id()));
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
        Ok(Self(path))
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

pub use check::check_tables;
pub use execute::{Launch, check_scheduling, execute};
pub use recorder::add_recorder;
pub use summary::{Summary, finish};
