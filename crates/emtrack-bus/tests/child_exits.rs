//! A child's exit wakes the loop through a signalfd (SIGCHLD), and the child starts with no
//! signal blocked. Its own test binary without the libtest harness: SIGCHLD is blocked per
//! thread, and the harness's other threads would receive it (and discard it) instead.

use std::time::Duration;

use emtrack_bus::event_loop::{EventLoop, Flow, Wake};

fn main() {
    let mut events = EventLoop::new();
    events
        .child_exits("child")
        .expect("signalfd")
        .tick("timeout", Duration::from_secs(10))
        .expect("tick");
    // The child reports its own blocked-signal mask, then exits.
    let child = std::process::Command::new("sh")
        .args(["-c", "grep SigBlk /proc/self/status"])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("sh starts");
    let mut woken = None;
    events
        .run(|wake| {
            woken = Some(wake);
            Flow::Stop
        })
        .expect("loop");
    assert_eq!(
        woken,
        Some(Wake::ChildExited("child")),
        "woken by the exit, not the 10 s timeout"
    );
    let out = child.wait_with_output().expect("reaped");
    let mask = String::from_utf8_lossy(&out.stdout);
    assert!(
        mask.trim().ends_with("0000000000000000"),
        "SIGCHLD stays blocked in the child: {mask}"
    );
    println!(
        "child exit woke the loop; the child's mask: {}",
        mask.trim()
    );
}
