//! The workspace's own rules, read from its manifests.

use std::path::Path;

use emtrack_tests::repo_dir;

/// The `.rs` files under `dir`, recursively.
fn sources(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = e.path();
        if path.is_dir() {
            sources(&path, out);
        } else if path.extension().is_some_and(|x| x == "rs") {
            out.push(path);
        }
    }
}

/// Whether `file` holds a unit test (`#[test]` or a `#[cfg(test)]` module).
fn has_unit_test(file: &Path) -> bool {
    let text = std::fs::read_to_string(file).unwrap_or_else(|e| panic!("{file:?}: {e}"));
    text.contains("#[test]") || text.contains("#[cfg(test)]")
}

/// A target with `test = false` builds no test binary, so cargo would never run a unit test
/// written in it: the saving on the build (no test binary linked for a crate without unit
/// tests) must not hide a test. Each such target's sources hold none.
#[test]
fn a_target_without_a_test_binary_has_no_unit_tests() {
    let root = repo_dir();
    let mut manifests = vec![root.join("tests/Cargo.toml")];
    for group in ["crates", "services"] {
        for e in std::fs::read_dir(root.join(group)).expect(group).flatten() {
            manifests.push(e.path().join("Cargo.toml"));
        }
    }
    let (mut checked, mut hidden) = (0, Vec::new());
    for manifest in manifests.iter().filter(|m| m.is_file()) {
        let text = std::fs::read_to_string(manifest).expect("a manifest");
        let toml: toml::Table =
            toml::from_str(&text).unwrap_or_else(|e| panic!("{manifest:?}: {e}"));
        let dir = manifest.parent().expect("a crate dir");
        let untested =
            |t: &toml::Value| t.get("test").and_then(toml::Value::as_bool) == Some(false);
        let mut files = Vec::new();
        if toml.get("lib").is_some_and(untested) {
            // The library: every source but the binary's.
            sources(&dir.join("src"), &mut files);
            files.retain(|f| !f.ends_with("src/main.rs"));
        }
        for bin in toml
            .get("bin")
            .and_then(toml::Value::as_array)
            .into_iter()
            .flatten()
        {
            if untested(bin) {
                let path = bin
                    .get("path")
                    .and_then(toml::Value::as_str)
                    .unwrap_or("src/main.rs");
                files.push(dir.join(path));
            }
        }
        for f in files {
            checked += 1;
            if has_unit_test(&f) {
                hidden.push(f.strip_prefix(&root).unwrap_or(&f).display().to_string());
            }
        }
    }
    assert!(
        checked >= 8,
        "only {checked} sources of `test = false` targets found"
    );
    assert!(
        hidden.is_empty(),
        "unit tests that cargo never builds (their target has `test = false` in its Cargo.toml): {hidden:?}"
    );
}
