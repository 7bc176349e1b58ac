//! emtrack's end-to-end harness: the tests in `tests/tests/` run the real binaries that
//! `cargo test --workspace` builds next to them, and check what they print and write.

#![forbid(unsafe_code)]

use std::path::PathBuf;

/// Path of a workspace binary built in the same profile as the running test.
///
/// The test executable lives in `target/<profile>/deps/`; the binaries one level up. Cargo
/// builds every binary of the workspace for `cargo test --workspace` (the CLI crate has
/// integration tests of its own), so a missing binary means the test was run on its own:
/// build the workspace first.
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

/// A fresh directory under the system temp dir, removed when dropped.
pub struct TempDir(PathBuf);

impl TempDir {
    /// Creates `<tmp>/emtrack-<tag>-<pid>-<n>`.
    pub fn new(tag: &str) -> Self {
        static COUNTER: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let path = std::env::temp_dir().join(format!("emtrack-{tag}-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&path).expect("temp dir");
        Self(path)
    }

    /// The directory.
    pub fn path(&self) -> &std::path::Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
