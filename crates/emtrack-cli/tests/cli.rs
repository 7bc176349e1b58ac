//! The `emtrack` command line refuses what it cannot do, with a message naming the culprit.

use std::process::{Command, Output};

fn emtrack(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_emtrack"))
        .args(args)
        .output()
        .expect("the emtrack binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn help_lists_the_commands() {
    let o = emtrack(&["--help"]);
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stdout).contains("sim"));
}

#[test]
fn unknown_names_are_refused_by_name() {
    for (args, culprit, hint) in [
        (vec!["sim", "--scenario", "spiral"], "spiral", "radial"),
        (vec!["sim", "--truth", "oracle"], "oracle", "consistent"),
        (
            vec!["sim", "--filters", "paper,kalman"],
            "kalman",
            "bearing-only",
        ),
    ] {
        let o = emtrack(&args);
        assert_eq!(o.status.code(), Some(1), "{args:?}");
        let msg = stderr(&o);
        assert!(
            msg.contains(culprit) && msg.contains(hint),
            "{args:?}: {msg}"
        );
    }
}

#[test]
fn impossible_requests_are_refused() {
    for (args, expect) in [
        (vec!["sim", "--runs", "0"], "runs"),
        (vec!["sim", "--filters", "ekf,ekf"], "twice"),
        (vec!["sim", "--gate", "1.5"], "gate_probability"),
        (vec!["sim", "--runs=-3"], "runs"),
    ] {
        let o = emtrack(&args);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(stderr(&o).contains(expect), "{args:?}: {}", stderr(&o));
    }
}

#[test]
fn an_unwritable_output_is_an_error_not_a_panic() {
    let o = emtrack(&["sim", "--runs", "2", "--json", "/nonexistent-dir/out.json"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("/nonexistent-dir/out.json"),
        "{}",
        stderr(&o)
    );
}
