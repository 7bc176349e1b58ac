//! Input generators: valid documents with hostile edits, raw bytes, and float edge cases.

use proptest::prelude::*;

/// Tokens that break parsers in interesting ways: float and integer edge cases in the spellings
/// of YAML, TOML and JSON, quotes, brackets, YAML anchors and tags, control characters, a BOM.
pub const TOKENS: &[&str] = &[
    "nan",
    "NaN",
    ".nan",
    "inf",
    "-inf",
    ".inf",
    "-.inf",
    "1e309",
    "-1e309",
    "-1",
    "0",
    "-0",
    "4294967296",
    "18446744073709551616",
    "9223372036854775807",
    "-9223372036854775808",
    "1e-320",
    "0x10",
    "1_000",
    "\"",
    "'",
    "[",
    "]",
    "{",
    "}",
    ",",
    ":",
    ": ",
    "- ",
    "\n",
    "\r\n",
    "\t",
    "#",
    "=",
    "~",
    "null",
    "true",
    "&a ",
    "*a",
    "<<: *a",
    "!!binary ",
    "!!str ",
    "\\u0000",
    "\\ud800",
    "\u{feff}",
    "é",
    "\0",
    "[[",
    "]]",
    "...",
    "---",
];

/// One edit of a byte string; positions wrap around the current length.
#[derive(Debug, Clone)]
pub enum Edit {
    /// Overwrite one byte.
    Set(usize, u8),
    /// Insert one byte.
    Insert(usize, u8),
    /// Remove up to `n` bytes.
    Remove(usize, usize),
    /// Splice in one of [`TOKENS`].
    Token(usize, usize),
    /// Repeat a span (grows documents, duplicates keys).
    Repeat(usize, usize),
    /// Cut the document here.
    Truncate(usize),
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(p, b)| Edit::Set(p, b)),
        (any::<usize>(), any::<u8>()).prop_map(|(p, b)| Edit::Insert(p, b)),
        (any::<usize>(), 1usize..16).prop_map(|(p, n)| Edit::Remove(p, n)),
        (any::<usize>(), 0..TOKENS.len()).prop_map(|(p, t)| Edit::Token(p, t)),
        (any::<usize>(), 1usize..64).prop_map(|(p, n)| Edit::Repeat(p, n)),
        any::<usize>().prop_map(Edit::Truncate),
    ]
}

/// Applies `edits` to `base`.
pub fn apply(base: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut out = base.to_vec();
    for e in edits {
        let at = |p: usize, len: usize| if len == 0 { 0 } else { p % (len + 1) };
        match *e {
            Edit::Set(p, b) if !out.is_empty() => {
                let i = p % out.len();
                out[i] = b;
            }
            Edit::Set(..) => {}
            Edit::Insert(p, b) => {
                let i = at(p, out.len());
                out.insert(i, b);
            }
            Edit::Remove(p, n) => {
                let i = at(p, out.len());
                let end = (i + n).min(out.len());
                out.drain(i..end);
            }
            Edit::Token(p, t) => {
                let i = at(p, out.len());
                out.splice(i..i, TOKENS[t].bytes());
            }
            Edit::Repeat(p, n) => {
                let i = at(p, out.len());
                let end = (i + n).min(out.len());
                let span = out[i..end].to_vec();
                out.splice(i..i, span);
            }
            Edit::Truncate(p) => {
                let i = at(p, out.len());
                out.truncate(i);
            }
        }
    }
    out
}

/// One of `bases` with up to `max_edits` edits.
pub fn mutated(bases: Vec<Vec<u8>>, max_edits: usize) -> impl Strategy<Value = Vec<u8>> {
    (
        proptest::sample::select(bases),
        proptest::collection::vec(edit(), 0..=max_edits),
    )
        .prop_map(|(base, edits)| apply(&base, &edits))
}

/// Bytes that print as an escaped string in failure reports.
#[derive(Clone, PartialEq, Eq)]
pub struct Bytes(pub Vec<u8>);

impl std::fmt::Debug for Bytes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "b\"{}\"", self.0.escape_ascii())
    }
}

impl std::ops::Deref for Bytes {
    type Target = Vec<u8>;
    fn deref(&self) -> &Vec<u8> {
        &self.0
    }
}

/// Mostly mutated `bases`, sometimes raw bytes up to `max_len`.
pub fn hostile_bytes(bases: Vec<Vec<u8>>, max_len: usize) -> impl Strategy<Value = Bytes> {
    let raw = prop_oneof![
        8 => mutated(bases, 6),
        1 => proptest::collection::vec(any::<u8>(), 0..max_len),
        1 => proptest::collection::vec(
            proptest::sample::select(TOKENS.iter().map(|t| t.as_bytes().to_vec()).collect::<Vec<_>>()),
            0..24,
        )
        .prop_map(|parts| parts.concat()),
    ];
    raw.prop_map(Bytes)
}

/// Floats a parser or filter must survive: NaN, ±∞, ±0, subnormals, the extremes, and ordinary
/// values of every magnitude.
pub fn edge_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(0.0),
        Just(-0.0),
        Just(f64::MIN_POSITIVE),
        Just(5e-324),
        Just(f64::MAX),
        Just(f64::MIN),
        Just(1e154),
        Just(-1.0),
        -1e6..1e6f64,
        any::<f64>(),
    ]
}

/// Integers at the edges of `u64`.
pub fn edge_u64() -> impl Strategy<Value = u64> {
    prop_oneof![
        Just(0),
        Just(1),
        Just(u64::MAX),
        Just(u64::MAX - 1),
        Just(i64::MAX as u64),
        Just(u64::from(u32::MAX)),
        any::<u64>(),
    ]
}

/// A TOML value that does not belong where it is put.
pub fn toml_value() -> impl Strategy<Value = toml::Value> {
    use toml::Value;
    prop_oneof![
        edge_f64().prop_map(Value::Float),
        prop_oneof![
            Just(i64::MIN),
            Just(-1i64),
            Just(0),
            Just(1),
            Just(i64::MAX),
            Just(u32::MAX as i64 + 1),
            any::<i64>()
        ]
        .prop_map(Value::Integer),
        prop_oneof![
            Just(String::new()),
            Just("nan".to_owned()),
            Just("/nonexistent/file".to_owned()),
            Just("../../../../etc/passwd".to_owned()),
            Just("a/b/**".to_owned()),
            Just("x".repeat(300)),
            "\\PC{0,12}",
        ]
        .prop_map(Value::String),
        any::<bool>().prop_map(Value::Boolean),
        Just(Value::Array(vec![])),
        proptest::collection::vec(edge_f64().prop_map(Value::Float), 1..5).prop_map(Value::Array),
        Just(Value::Table(toml::Table::new())),
    ]
}

/// One change of a TOML document's value tree.
#[derive(Debug, Clone)]
pub enum TomlChange {
    /// Replace the value at leaf `i` (modulo the leaf count).
    Replace(usize, toml::Value),
    /// Remove leaf `i`.
    Remove(usize),
    /// Add an unknown key next to leaf `i`.
    Unknown(usize),
}

/// Changes to a TOML tree.
pub fn toml_changes() -> impl Strategy<Value = Vec<TomlChange>> {
    proptest::collection::vec(
        prop_oneof![
            4 => (any::<usize>(), toml_value()).prop_map(|(i, v)| TomlChange::Replace(i, v)),
            1 => any::<usize>().prop_map(TomlChange::Remove),
            1 => any::<usize>().prop_map(TomlChange::Unknown),
        ],
        0..4,
    )
}

/// Applies `changes` to `table`: leaves are numbered depth first.
pub fn apply_toml(table: &toml::Table, changes: &[TomlChange]) -> toml::Table {
    let mut out = table.clone();
    for change in changes {
        let leaves = leaf_paths(&out, &mut Vec::new());
        if leaves.is_empty() {
            break;
        }
        let path = match change {
            TomlChange::Replace(i, _) | TomlChange::Remove(i) | TomlChange::Unknown(i) => {
                &leaves[*i % leaves.len()]
            }
        };
        let (last, parents) = path.split_last().expect("leaf paths are never empty");
        let mut node = &mut out;
        for key in parents {
            match node.get_mut(key) {
                Some(toml::Value::Table(t)) => node = t,
                _ => return out,
            }
        }
        match change {
            TomlChange::Replace(_, v) => {
                node.insert(last.clone(), v.clone());
            }
            TomlChange::Remove(_) => {
                node.remove(last);
            }
            TomlChange::Unknown(_) => {
                node.insert(format!("{last}_typo"), toml::Value::Integer(1));
            }
        }
    }
    out
}

fn leaf_paths(table: &toml::Table, prefix: &mut Vec<String>) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    for (key, value) in table {
        prefix.push(key.clone());
        match value {
            toml::Value::Table(t) if !t.is_empty() => out.extend(leaf_paths(t, prefix)),
            _ => out.push(prefix.clone()),
        }
        prefix.pop();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edits_wrap_positions_and_never_panic() {
        let base = b"key: 1".to_vec();
        let edits = [
            Edit::Set(1000, b'x'),
            Edit::Remove(3, 100),
            Edit::Token(7, 0),
            Edit::Repeat(0, 64),
            Edit::Truncate(usize::MAX),
        ];
        assert_eq!(apply(&base, &edits[..1]), b"key:x1".to_vec());
        let out = apply(&base, &edits);
        assert!(out.len() <= 2 * (base.len() + 3));
        let on_empty = [Edit::Set(3, b'x'), Edit::Remove(9, 4), Edit::Truncate(5)];
        assert_eq!(apply(b"", &on_empty), Vec::<u8>::new());
        assert_eq!(
            apply(b"", &[Edit::Token(99, 1)]),
            TOKENS[1].as_bytes().to_vec()
        );
    }

    #[test]
    fn toml_changes_reach_nested_leaves() {
        let table: toml::Table = toml::from_str("a = 1\n[b]\nc = 2\n[b.d]\ne = 3\n").unwrap();
        let replaced = apply_toml(
            &table,
            &[TomlChange::Replace(2, toml::Value::Float(f64::NAN))],
        );
        let e = replaced["b"]["d"]["e"].as_float().unwrap();
        assert!(e.is_nan());
        let removed = apply_toml(&table, &[TomlChange::Remove(0)]);
        assert!(!removed.contains_key("a"));
        let unknown = apply_toml(&table, &[TomlChange::Unknown(1)]);
        assert_eq!(unknown["b"]["c_typo"].as_integer(), Some(1));
    }
}
