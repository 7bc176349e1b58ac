//! Says, before any test runs, which system programs the test suite would use are missing
//! here and what that skips: each test that needs one skips itself without it (and says so),
//! so the rest of the suite still runs. `.ci/run` installs them all and sets
//! `EMTRACK_REQUIRE_ALL`, which turns a skip into a failure.
//!
//! Rerun when PATH or a directory on it changes (a program installed), so the warning is fresh.

/// The programs, and what each is for.
const PROGRAMS: [(&str, &str); 5] = [
    (
        "ffmpeg",
        "draws the frames of one pipe-camera test (the others use tests/python/spot_frames.py)",
    ),
    ("openssl", "makes the certificates of the TLS test"),
    (
        "prlimit",
        "takes the launcher's real-time permission away in the scheduling test (and the \
         recorder test that limits the recorder's file size with it)",
    ),
    (
        "setpriv",
        "drops the launcher's capabilities in the scheduling test",
    ),
    (
        "nice",
        "runs the bench's command flooder below the pipeline",
    ),
];

fn main() {
    println!("cargo:rerun-if-env-changed=PATH");
    let path = std::env::var_os("PATH").unwrap_or_default();
    let dirs: Vec<_> = std::env::split_paths(&path).collect();
    for dir in &dirs {
        if dir.is_dir() {
            println!("cargo:rerun-if-changed={}", dir.display());
        }
    }
    for (program, what) in PROGRAMS {
        if !dirs.iter().any(|d| d.join(program).is_file()) {
            println!("cargo:warning=`{program}` is not on PATH: the test that {what} is skipped");
        }
    }
    if !dirs.iter().any(|d| d.join("python3").is_file()) {
        println!(
            "cargo:warning=`python3` is not on PATH: the tests against independent peers (PyPI's \
             iceoryx2, eclipse-zenoh, pymavlink, mcap, rosbags, stonesoup) cannot run; install python3 with venv"
        );
    }
}
