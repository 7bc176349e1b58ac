//! `emtrack run --check`: every process's `[process.config]` table checked against its
//! service's configuration, before anything starts, with errors that point at the user's own
//! file: its path, the process, the table and the line.
//!
//! The tables are deserialized straight from the user's text (with spans), so an unknown key,
//! a wrong type or a missing field is reported where it was written, not in the copy the
//! launcher hands the process. Then each service's own check runs (the camera model loads, the
//! source opens, the tracker accepts its noise, the Zenoh configs load), as the process itself
//! would at start. Executables emtrack does not know (a detector in another language) are not
//! checked: they report their own errors when they start.

use std::ops::Range;
use std::path::Path;

use emtrack_supervisor::RunConfig;
use serde::de::DeserializeOwned;
use toml::Spanned;
use toml::de::{DeTable, DeValue, ValueDeserializer};

/// One thing wrong with a process's table.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// The process.
    pub process: String,
    /// The table, e.g. `process.config.sim`.
    pub table: String,
    /// 1-based line in the user's file, where known.
    pub line: Option<usize>,
    /// What is wrong.
    pub message: String,
}

impl Problem {
    /// `FILE:LINE: process `NAME`, [TABLE]: MESSAGE`.
    pub fn render(&self, file: &Path) -> String {
        let at = self.line.map_or_else(
            || file.display().to_string(),
            |l| format!("{}:{l}", file.display()),
        );
        format!(
            "{at}: process `{}`, [{}]: {}",
            self.process, self.table, self.message
        )
    }
}

/// What an executable's table is checked as.
enum Service {
    Camera,
    Detector,
    PeakDetector,
    Estimator,
    Planner,
    Gateway,
    Vehicle,
    Recorder,
}

impl Service {
    fn of(executable: &str) -> Option<Self> {
        let name = Path::new(executable).file_name()?.to_str()?;
        Some(match name {
            "emtrack-camera" => Self::Camera,
            "emtrack-detector" => Self::Detector,
            "emtrack-peak-detector" => Self::PeakDetector,
            "emtrack-estimator" => Self::Estimator,
            "emtrack-planner" => Self::Planner,
            "emtrack-gateway" => Self::Gateway,
            "emtrack-vehicle" => Self::Vehicle,
            "emtrack-recorder" => Self::Recorder,
            _ => return None,
        })
    }

    /// Deserializes `table` as this service's config and runs its own check in `dir`.
    fn check(&self, table: Spanned<DeValue<'_>>, dir: &Path) -> Result<(), Failure> {
        fn with<T: DeserializeOwned>(
            table: Spanned<DeValue<'_>>,
            check: impl FnOnce(&T) -> anyhow::Result<()>,
        ) -> Result<(), Failure> {
            let config = T::deserialize(ValueDeserializer::from(table)).map_err(|e| Failure {
                span: e.span(),
                message: e.message().trim_end().to_owned(),
            })?;
            check(&config).map_err(|e| Failure {
                span: None,
                message: format!("{e:#}"),
            })
        }
        match self {
            Self::Camera => with(table, |c| emtrack_camera::check(c, dir)),
            Self::Detector => with(table, |c| emtrack_detector::check(c, dir)),
            Self::PeakDetector => with(table, |c| emtrack_peak_detector::check(c, dir)),
            Self::Estimator => with(table, emtrack_estimator::check),
            Self::Planner => with(table, emtrack_planner::check),
            Self::Gateway => with(table, |c: &emtrack_gateway::GatewayConfig| c.check(dir)),
            Self::Vehicle => with(table, |c| emtrack_vehicle::check(c, dir)),
            Self::Recorder => with(table, |c| emtrack_recorder::check(c, dir)),
        }
    }
}

struct Failure {
    span: Option<Range<usize>>,
    message: String,
}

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

/// Checks every `[[process]]` of `config` (already loaded, so its text parses).
pub fn check(config: &RunConfig) -> Vec<Problem> {
    let text = config.text.as_str();
    let doc = match DeTable::parse(text) {
        Ok(d) => d,
        Err(e) => {
            return vec![Problem {
                process: "-".into(),
                table: "-".into(),
                line: e.span().map(|s| line_of(text, s.start)),
                message: e.message().trim_end().to_owned(),
            }];
        }
    };
    let tables: Vec<&Spanned<DeValue<'_>>> = doc
        .get_ref()
        .get("process")
        .and_then(|p| p.get_ref().as_array())
        .map(|a| a.iter().collect())
        .unwrap_or_default();
    let mut problems = Vec::new();
    for (spec, entry) in config.processes.iter().zip(tables) {
        let Some(service) = Service::of(&spec.executable) else {
            tracing::info!(process = %spec.name, executable = %spec.executable, "not checked: not an emtrack service");
            continue;
        };
        let table = entry
            .get_ref()
            .as_table()
            .and_then(|t| t.get("config"))
            .cloned()
            .unwrap_or_else(|| Spanned::new(entry.span(), DeValue::Table(DeTable::new())));
        let whole = table.span();
        if let Err(f) = service.check(table.clone(), &config.dir) {
            let at = f.span.clone().unwrap_or(whole.clone());
            problems.push(Problem {
                process: spec.name.clone(),
                table: table_at(&table, "process.config", &at)
                    .unwrap_or_else(|| "process.config".to_owned()),
                line: Some(line_of(text, at.start)),
                message: f.message,
            });
        }
    }
    problems
}

#[cfg(test)]
mod tests {
    use super::*;

    fn demo_with(edit: impl FnOnce(String) -> String) -> (tempdir::Dir, RunConfig) {
        let dir = tempdir::Dir::new();
        let demo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config");
        std::fs::copy(demo.join("camera.yaml"), dir.0.join("camera.yaml")).expect("copy");
        let text = edit(std::fs::read_to_string(demo.join("demo.toml")).expect("demo.toml"));
        let path = dir.0.join("run.toml");
        std::fs::write(&path, text).expect("write");
        std::fs::create_dir_all(dir.0.join("zenoh")).expect("zenoh dir");
        for f in std::fs::read_dir(demo.join("zenoh"))
            .expect("zenoh")
            .flatten()
        {
            std::fs::copy(f.path(), dir.0.join("zenoh").join(f.file_name())).expect("copy");
        }
        let config = RunConfig::load(&path).expect("loads");
        (dir, config)
    }

    mod tempdir {
        pub struct Dir(pub std::path::PathBuf);
        impl Dir {
            pub fn new() -> Self {
                static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
                let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let p =
                    std::env::temp_dir().join(format!("emtrack-check-{}-{n}", std::process::id()));
                std::fs::create_dir_all(&p).expect("temp dir");
                Self(p)
            }
        }
        impl Drop for Dir {
            fn drop(&mut self) {
                let _ = std::fs::remove_dir_all(&self.0);
            }
        }
    }

    #[test]
    fn the_demo_passes() {
        let (_dir, config) = demo_with(|t| t);
        assert_eq!(check(&config), vec![]);
    }

    #[test]
    fn an_unknown_key_is_reported_at_its_line_in_its_table() {
        let (_dir, config) = demo_with(|t| {
            t.replace(
                "exposure_us = 5000\n",
                "exposure_us = 5000\nframe_rat = 50\n",
            )
        });
        let line = config
            .text
            .lines()
            .position(|l| l.starts_with("frame_rat ="))
            .expect("the typo")
            + 1;
        let problems = check(&config);
        assert_eq!(problems.len(), 1, "{problems:?}");
        let p = &problems[0];
        assert_eq!(p.process, "camera");
        assert_eq!(p.table, "process.config.sim");
        assert_eq!(p.line, Some(line));
        assert!(
            p.message.contains("unknown field `frame_rat`"),
            "{}",
            p.message
        );
        let text = p.render(Path::new("run.toml"));
        assert!(
            text.starts_with(&format!(
                "run.toml:{line}: process `camera`, [process.config.sim]: "
            )),
            "{text}"
        );
    }

    #[test]
    fn a_wrong_type_and_a_failing_service_check_name_the_process() {
        let (_dir, config) = demo_with(|t| {
            t.replace("frame_deadline_ms = 500", "frame_deadline_ms = \"soon\"")
                .replace("accel_sigma = 0.05", "accel_sigma = -1.0")
                .replace(
                    "camera_info = \"camera.yaml\"\nsource",
                    "camera_info = \"absent.yaml\"\nsource",
                )
        });
        let problems = check(&config);
        let by = |name: &str| {
            problems
                .iter()
                .find(|p| p.process == name)
                .unwrap_or_else(|| panic!("no problem for {name}: {problems:?}"))
        };
        assert!(
            by("detector").message.contains("invalid type"),
            "{:?}",
            by("detector")
        );
        assert!(
            by("estimator").message.contains("accel"),
            "{:?}",
            by("estimator")
        );
        assert!(
            by("camera").message.contains("absent.yaml"),
            "{:?}",
            by("camera")
        );
        assert_eq!(problems.len(), 3, "{problems:?}");
    }
}
