//! Every `emtrack …` command line the docs show parses with the real argument parser: a
//! renamed or removed flag fails here, naming the document and the line.

use clap::{CommandFactory, Parser};

use crate::Cli;

/// The subcommands a documented command line starts with: the parser's own, less the hidden
/// ones (`emtrack --help` lists the same), so a new subcommand's lines are checked too.
fn commands() -> Vec<String> {
    Cli::command()
        .get_subcommands()
        .filter(|c| !c.is_hide_set())
        .map(|c| c.get_name().to_owned())
        .collect()
}

/// Splits a shell word list, honouring single and double quotes.
fn words(line: &str) -> Vec<String> {
    let (mut out, mut word, mut quote, mut any) = (Vec::new(), String::new(), None, false);
    for c in line.chars() {
        match (quote, c) {
            (None, '\'' | '"') => {
                quote = Some(c);
                any = true;
            }
            (Some(q), c) if c == q => quote = None,
            (None, c) if c.is_whitespace() => {
                if any {
                    out.push(std::mem::take(&mut word));
                    any = false;
                }
            }
            (_, c) => {
                word.push(c);
                any = true;
            }
        }
    }
    if any {
        out.push(word);
    }
    out
}

/// The `emtrack` command lines of `text`, with their 1-based line numbers: from `emtrack
/// <subcommand>` to the end of the code span, the line (a `\` or a code span left open
/// continues it), or a shell operator.
fn command_lines(text: &str) -> Vec<(usize, Vec<String>)> {
    let commands = commands();
    let mut joined = Vec::new();
    let mut pending: Option<(usize, String)> = None;
    let mut fenced = false;
    for (i, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            joined.extend(pending.take());
            continue;
        }
        let (start, mut acc) = pending.take().unwrap_or((i + 1, String::new()));
        acc.push_str(line.trim_end_matches('\\'));
        acc.push(' ');
        // Prose wraps an inline code span across lines; a fenced block has no spans.
        let open_span = !fenced && acc.matches('`').count() % 2 == 1 && i + 1 - start < 3;
        if line.ends_with('\\') || open_span {
            pending = Some((start, acc));
        } else {
            joined.push((start, acc));
        }
    }
    let mut found = Vec::new();
    for (n, line) in joined {
        for (at, _) in line.match_indices("emtrack ") {
            let before = line[..at].chars().next_back();
            if before.is_some_and(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
                continue;
            }
            let rest = &line[at + "emtrack ".len()..];
            let end = rest
                .find(['`', '|', ';', '>', '#', ')', '&'])
                .map_or(rest.len(), |i| i)
                .min(rest.find("&&").unwrap_or(usize::MAX));
            let args = words(&rest[..end]);
            let Some(first) = args.first() else { continue };
            if !commands.contains(first) {
                continue;
            }
            // A pattern, not a command: `emtrack sim --filters …`, `--config <file>`.
            if args
                .iter()
                .any(|a| a.contains('…') || a.contains("...") || a.starts_with('<'))
            {
                continue;
            }
            found.push((n, args));
        }
    }
    found
}

#[test]
fn every_command_line_in_the_docs_parses() {
    let mut failed = Vec::new();
    let mut parsed = 0;
    for doc in emtrack_tests::documents() {
        let text = std::fs::read_to_string(&doc).unwrap_or_else(|e| panic!("{doc:?}: {e}"));
        // Relative to the repository: README.md and services/README.md are two documents.
        let repo = emtrack_tests::repo_dir();
        let name = doc.strip_prefix(&repo).unwrap_or(&doc);
        for (line, args) in command_lines(&text) {
            parsed += 1;
            let argv = std::iter::once("emtrack".to_owned()).chain(args.iter().cloned());
            let Err(e) = Cli::try_parse_from(argv) else {
                continue;
            };
            // A mention in prose (`emtrack run --check`, `emtrack sim --filters`) leaves out
            // what the reader fills in; a flag or a value the parser does not know is what a
            // doc must not show.
            let mention = matches!(
                e.kind(),
                clap::error::ErrorKind::MissingRequiredArgument
                    | clap::error::ErrorKind::DisplayHelp
                    | clap::error::ErrorKind::DisplayVersion
            ) || (e.kind() == clap::error::ErrorKind::InvalidValue
                && args.last().is_some_and(|a| a.starts_with("--"))
                && e.to_string().contains("a value is required"));
            if !mention {
                failed.push(format!(
                    "{}:{line}: emtrack {}: {}",
                    name.display(),
                    args.join(" "),
                    e.kind()
                ));
            }
        }
    }
    assert!(
        parsed >= 20,
        "only {parsed} command lines found: the scan is broken"
    );
    assert!(failed.is_empty(), "{}", failed.join("\n"));
}

#[test]
fn the_scan_takes_commands_and_leaves_patterns() {
    let text = "run `target/release/emtrack run config/demo.toml --duration 20` && more\n\
                `emtrack sim --filters …` and emtrack-camera \\\n\
                emtrack view --wait-s 10 | jq\n\
                cargo build && emtrack bench --quick # comment\n\
                a span over lines, `emtrack sim --truth consistent\n\
                --seed 7`, then prose\n\
                ```\n\
                emtrack report a.mcap\n\
                ```";
    let found: Vec<Vec<String>> = command_lines(text).into_iter().map(|(_, a)| a).collect();
    assert_eq!(
        found,
        vec![
            vec!["run", "config/demo.toml", "--duration", "20"],
            vec!["view", "--wait-s", "10"],
            vec!["bench", "--quick"],
            vec!["sim", "--truth", "consistent", "--seed", "7"],
            vec!["report", "a.mcap"],
        ]
    );
    // A removed flag fails to parse: the check can fail.
    let e =
        Cli::try_parse_from(["emtrack", "run", "x.toml", "--no-such-flag"]).expect_err("refused");
    assert_eq!(e.kind(), clap::error::ErrorKind::UnknownArgument);
    assert_eq!(words(r#"a 'b c' "d""#), ["a", "b c", "d"]);
}
