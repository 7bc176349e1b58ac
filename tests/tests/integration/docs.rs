//! The docs against the code: every repository path and run config they name exists, and the
//! front-end checklist of docs/messages.md gives the QoS and the counters the code uses (and
//! the Python front end publishes). The command lines they show are parsed by the real
//! argument parser in the `emtrack` binary's own tests (`crates/emtrack-cli/src/docs_check.rs`).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use emtrack_bus::{Qos, frame_qos};
use emtrack_msgs::counters::front_end::FrontEnd;
use emtrack_tests::{documents, repo_dir};

/// The top-level folders a repository path in the docs starts with. Not `target/`: it holds
/// what a build makes, not what the repository has.
const ROOTS: [&str; 8] = [
    "crates/",
    "services/",
    "config/",
    "docs/",
    "tests/",
    "examples/",
    "bench/",
    ".ci/",
];

/// The repository paths named in `text`: words starting with one of [`ROOTS`] or naming a
/// top-level file, without a trailing `:line`, punctuation, or anything after a placeholder
/// (`<sensor>`, `*`, `{utc}`, `…`).
fn paths_named(text: &str) -> BTreeSet<String> {
    let is_path_char = |c: char| c.is_ascii_alphanumeric() || "_-./".contains(c);
    let mut found = BTreeSet::new();
    for root in ROOTS {
        for (start, _) in text.match_indices(root) {
            // Inside a longer word, a URL or a variable: not a repository path.
            let before = text[..start].chars().next_back();
            if before.is_some_and(|c| is_path_char(c) || ":<$~".contains(c)) {
                continue;
            }
            let rest = &text[start..];
            let end = rest
                .char_indices()
                .find(|(_, c)| !is_path_char(*c))
                .map_or(rest.len(), |(i, _)| i);
            // A placeholder follows: the path is a pattern, not a file.
            if rest[end..]
                .chars()
                .next()
                .is_some_and(|c| "<*{…".contains(c))
            {
                continue;
            }
            let path = rest[..end].trim_end_matches(['.', '/', '-']);
            if path.len() <= root.len() {
                continue;
            }
            found.insert(path.to_owned());
        }
    }
    found
}

/// Every document ([`documents`]) with the repository paths it names ([`paths_named`]): read
/// and scanned once for the tests that use them.
fn named_paths() -> &'static [(PathBuf, BTreeSet<String>)] {
    static NAMED: OnceLock<Vec<(PathBuf, BTreeSet<String>)>> = OnceLock::new();
    NAMED.get_or_init(|| {
        documents()
            .into_iter()
            .map(|doc| {
                let text = std::fs::read_to_string(&doc).unwrap_or_else(|e| panic!("{doc:?}: {e}"));
                let paths = paths_named(&text);
                (doc, paths)
            })
            .collect()
    })
}

#[test]
fn every_path_the_docs_name_exists() {
    let root = repo_dir();
    let mut missing = Vec::new();
    let mut checked = 0;
    for (doc, paths) in named_paths() {
        for path in paths {
            checked += 1;
            if !root.join(path).exists() {
                missing.push(format!(
                    "{}: `{path}`",
                    doc.strip_prefix(&root).unwrap_or(doc).display()
                ));
            }
        }
    }
    assert!(
        checked > 100,
        "only {checked} paths found: the scan is broken"
    );
    assert!(
        missing.is_empty(),
        "named but absent:\n{}",
        missing.join("\n")
    );
}

#[test]
fn the_path_scan_finds_what_it_should_and_skips_patterns() {
    let found = paths_named(
        "see `crates/emtrack-bus/src/service.rs:42`, config/demo.toml. A pattern \
         `config/*.toml`, `docs/<x>.md`, a URL https://x.org/docs/y, and target/release/emtrack.",
    );
    let want: BTreeSet<String> = ["crates/emtrack-bus/src/service.rs", "config/demo.toml"]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
    assert_eq!(found, want);
}

/// docs/messages.md, read once for the tests that hold it against the code.
fn messages_md() -> &'static str {
    static TEXT: OnceLock<String> = OnceLock::new();
    TEXT.get_or_init(|| {
        std::fs::read_to_string(repo_dir().join("docs/messages.md")).expect("messages.md")
    })
}

/// The part of docs/messages.md after the first `start`, up to the next `start`, and, if
/// `end` is given, up to the first `end` in it.
fn section(start: &str, end: Option<&str>) -> Option<&'static str> {
    let after = messages_md().split(start).nth(1)?;
    Some(end.map_or(after, |end| after.split(end).next().unwrap_or(after)))
}

/// The rows of the "Services" table of docs/messages.md: service → its QoS column.
fn service_table() -> Vec<(String, String)> {
    let section = section("## Services", Some("\n## ")).expect("a Services section");
    section
        .lines()
        .filter(|l| l.starts_with("| `<ns>"))
        .map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            (cells[1].trim_matches('`').to_owned(), cells[5].to_owned())
        })
        .collect()
}

/// `publishers / subscribers / buffer / history` as the table writes it.
fn written(q: Qos) -> String {
    format!(
        "{} / {} / {} / {}",
        q.max_publishers, q.max_subscribers, q.buffer, q.history
    )
}

#[test]
fn the_services_table_and_the_checklist_give_the_codes_qos() {
    let table = service_table();
    assert!(table.len() >= 11, "{table:?}");
    let qos_of = |service: &str| -> Option<Qos> {
        Some(match service.rsplit('/').next()? {
            "frame" => frame_qos(),
            "pose" => Qos::POSE,
            "truth" | "scene_truth" | "measurement" | "candidates" | "estimate"
            | "estimator_input" => Qos::STREAM,
            "tracks" => Qos::TRACKS,
            "patch" => Qos::PATCH,
            "cmd_vel" | "command" | "command_ack" | "status" => Qos::LATEST,
            _ => return None,
        })
    };
    let mut compared = 0;
    for (service, column) in &table {
        let Some(qos) = qos_of(service) else { continue };
        compared += 1;
        assert!(
            column.starts_with(&written(qos)),
            "docs/messages.md: {service} is written `{column}`; the code's QoS is {}",
            written(qos)
        );
    }
    assert_eq!(
        compared,
        table.len() - 1,
        "every data service compared: {table:?}"
    );
    // The checklist repeats them for a front end's own services.
    let checklist = section("## Writing another front end", None).expect("the checklist");
    // As read, not as wrapped.
    let checklist = checklist.split_whitespace().collect::<Vec<_>>().join(" ");
    let frame = frame_qos();
    for (what, phrase) in [
        (
            "frame",
            format!(
                "{} publisher, **{} subscribers**",
                frame.max_publishers, frame.max_subscribers
            ),
        ),
        (
            "frame buffer",
            format!("buffer {}, history {}", frame.buffer, frame.history),
        ),
        (
            "measurement",
            format!("the measurement service {}", written(Qos::STREAM)),
        ),
        (
            "status",
            format!("the status service {}", written(Qos::LATEST)),
        ),
    ] {
        assert!(
            checklist.contains(&phrase),
            "the checklist's {what} QoS is not `{phrase}` (docs/messages.md)"
        );
    }
}

/// The counters between the checklist's `<!-- front-end counters -->` and `<!-- end -->`.
fn checklist_counters() -> Vec<String> {
    let list = section("<!-- front-end counters -->", Some("<!-- end -->"))
        .expect("the checklist's counter list");
    list.split('`')
        .skip(1)
        .step_by(2)
        .map(str::to_owned)
        .collect()
}

#[test]
fn the_checklist_and_the_python_front_end_name_the_front_end_counters() {
    let names: Vec<String> = FrontEnd::NAMES.iter().map(|n| (*n).to_owned()).collect();
    assert_eq!(
        checklist_counters(),
        names,
        "docs/messages.md's checklist against emtrack_msgs::counters::front_end"
    );
    let python = repo_dir().join("examples/python/detector.py");
    let text = std::fs::read_to_string(&python).expect("detector.py");
    for name in &names {
        assert!(
            text.contains(&format!("\"{name}\"")),
            "{}: no counter \"{name}\"",
            python.display()
        );
    }
}

#[test]
fn every_config_the_docs_name_is_a_run_config_that_loads() {
    let root = repo_dir();
    let named: BTreeSet<&str> = named_paths()
        .iter()
        .flat_map(|(_, paths)| paths)
        .map(String::as_str)
        .filter(|p| p.starts_with("config/") && p.ends_with(".toml"))
        .collect();
    assert!(named.contains("config/demo.toml"), "{named:?}");
    for file in &named {
        let path: &Path = &root.join(file);
        emtrack_supervisor::RunConfig::load(path).unwrap_or_else(|e| panic!("{file}: {e:#}"));
    }
}
