//! The comma-separated lists of a recording (EuRoC's layout, shared by the camera's frame list
//! and the vehicle's pose list): the lines that hold data, with their line numbers for errors.

use std::path::Path;

use anyhow::{Context, Result};

/// The fields of every line of `path` that is neither blank nor a `#` comment, trimmed, with
/// its 1-based line number.
pub fn records(path: &Path) -> Result<Vec<(usize, Vec<String>)>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .map(|(i, l)| (i + 1, l.split(',').map(|f| f.trim().to_owned()).collect()))
        .collect())
}
