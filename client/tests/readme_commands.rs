//! The commands the README and the docs tell a user to type: every
//! `cargo run [--release] --bin NAME -- ARGS` in README.md and docs/**/*.md
//! names a binary that cargo finds from the workspace's top level (a bin
//! target of a default member: for weeks `cargo run --bin spout` failed
//! there, because the root package, which holds only the integration tests,
//! was cargo's sole default), and, for `spout`, its ARGS parse:
//! `spout ARGS --help` exits 0 (clap stops at `--help` only once every
//! argument before it is known and its value accepted).

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

/// The workspace's top level.
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("client/ sits in the workspace")
        .to_path_buf()
}

/// README.md and every Markdown file under docs/.
fn pages(root: &Path) -> Vec<PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .map(|e| e.expect("directory entry").path())
            .collect();
        entries.sort();
        for path in entries {
            if path.is_dir() {
                walk(&path, out);
            } else if path.extension().is_some_and(|x| x == "md") {
                out.push(path);
            }
        }
    }
    let mut out = vec![root.join("README.md")];
    walk(&root.join("docs"), &mut out);
    out
}

/// Shell-like words: whitespace-separated, "double" or 'single' quotes
/// keep a word together; `[`/`]` (optional parts in a usage line) dropped.
fn words(s: &str) -> Vec<String> {
    let (mut out, mut word, mut quote, mut any) = (Vec::new(), String::new(), None, false);
    for c in s.chars() {
        match (quote, c) {
            (Some(q), c) if c == q => quote = None,
            (Some(_), c) => word.push(c),
            (None, '"' | '\'') => {
                quote = Some(c);
                any = true;
            }
            (None, '[' | ']') => {}
            (None, c) if c.is_whitespace() => {
                if any || !word.is_empty() {
                    out.push(std::mem::take(&mut word));
                }
                any = false;
            }
            (None, c) => word.push(c),
        }
    }
    if any || !word.is_empty() {
        out.push(word);
    }
    out
}

/// One documented command: where it is, the binary, its arguments.
struct Documented {
    place: String,
    bin: String,
    args: Vec<String>,
}

/// Every `cargo run … --bin NAME -- ARGS` of a page (continued lines
/// joined; the command ends at a backtick, a shell comment, a pipe or a
/// redirection).
fn documented(path: &Path, root: &Path) -> Vec<Documented> {
    let text = common::read(path).replace("\\\n", " ");
    let name = path
        .strip_prefix(root)
        .unwrap_or(path)
        .display()
        .to_string();
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        for (at, _) in line.match_indices("cargo run ") {
            let rest = &line[at + "cargo run ".len()..];
            let end = [rest.find(['`', '#', '|', '>', ';']), rest.find("&&")]
                .into_iter()
                .flatten()
                .min()
                .unwrap_or(rest.len());
            let w = words(&rest[..end]);
            let place = format!(
                "{name}, line {} (or after): cargo run {}",
                n + 1,
                w.join(" ")
            );
            let split = w.iter().position(|x| x == "--").unwrap_or(w.len());
            let bin = w[..split]
                .windows(2)
                .find(|p| p[0] == "--bin")
                .map(|p| p[1].clone())
                .unwrap_or_else(|| panic!("{place}: no --bin NAME"));
            let args = w.get(split + 1..).unwrap_or_default().to_vec();
            out.push(Documented { place, bin, args });
        }
    }
    out
}

/// The bin targets cargo runs from the top level without `-p`: those of
/// the workspace's default members.
fn default_bins(root: &Path) -> Vec<String> {
    let out = Command::new(env!("CARGO"))
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(root)
        .output()
        .expect("cargo metadata runs");
    assert!(
        out.status.success(),
        "cargo metadata: {}",
        common::text(&out.stderr)
    );
    let meta: Value = serde_json::from_slice(&out.stdout).expect("cargo metadata prints JSON");
    let members = meta["workspace_default_members"]
        .as_array()
        .expect("workspace_default_members");
    let mut bins = Vec::new();
    for package in meta["packages"].as_array().expect("packages") {
        if !members.contains(&package["id"]) {
            continue;
        }
        for target in package["targets"].as_array().expect("targets") {
            if target["kind"]
                .as_array()
                .is_some_and(|k| k.iter().any(|k| k == "bin"))
            {
                bins.push(target["name"].as_str().expect("target name").to_string());
            }
        }
    }
    bins
}

#[test]
fn the_documented_commands_name_binaries_cargo_finds_and_parse() {
    let root = root();
    let commands: Vec<Documented> = pages(&root)
        .iter()
        .flat_map(|p| documented(p, &root))
        .collect();
    // The README's main command is among them (the scan works).
    assert!(
        commands
            .iter()
            .any(|c| c.place.starts_with("README.md") && c.bin == "spout" && c.args == ["demo"]),
        "README's `cargo run --release --bin spout -- demo` not found"
    );
    assert!(
        commands.len() >= 20,
        "only {} commands found",
        commands.len()
    );

    let bins = default_bins(&root);
    let mut failures = Vec::new();
    for c in &commands {
        if !bins.contains(&c.bin) {
            failures.push(format!(
                "{}: no bin target {:?} in the default members (they have {bins:?})",
                c.place, c.bin
            ));
            continue;
        }
        if c.bin != "spout" {
            continue;
        }
        let mut args: Vec<&str> = c.args.iter().map(String::as_str).collect();
        args.push("--help");
        let out = common::spout(&args);
        if !out.status.success() {
            failures.push(format!(
                "{}: `spout {}` exited {:?}: {}",
                c.place,
                args.join(" "),
                out.status.code(),
                common::text(&out.stderr).trim()
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn words_split_like_a_shell() {
    assert_eq!(
        words(r#"study fidelity --only "Magnus law loth" --out x"#),
        [
            "study",
            "fidelity",
            "--only",
            "Magnus law loth",
            "--out",
            "x"
        ]
    );
    assert_eq!(
        words("bench neighbours --builds 100 [--threads 2] [--json]"),
        [
            "bench",
            "neighbours",
            "--builds",
            "100",
            "--threads",
            "2",
            "--json"
        ]
    );
    assert_eq!(words(r#"--only """#), ["--only", ""]);
}
