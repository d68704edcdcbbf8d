//! The layering of the workspace, checked from cargo's own view of it (as rust-analyzer's tidy
//! tests do): the pure crates reach no IPC, no OS bindings, no real-time plumbing and no file
//! formats; no daemon depends on another daemon; no tool depends on a daemon; node roles are
//! spelled in `r4_bus::services::role` only.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

fn cargo() -> Command {
    let mut c = Command::new(std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into()));
    c.current_dir(root()).args(["--offline", "--locked"]);
    c
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Every workspace package: name → (folder relative to the root, direct dependency names).
fn workspace() -> BTreeMap<String, (String, Vec<String>)> {
    let out = cargo()
        .args(["metadata", "--format-version", "1", "--no-deps"])
        .output()
        .expect("run cargo metadata");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let root = std::fs::canonicalize(root()).unwrap();
    v["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let manifest = PathBuf::from(p["manifest_path"].as_str().unwrap());
            let dir = manifest.parent().unwrap().strip_prefix(&root).unwrap();
            let deps = p["dependencies"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|d| d["kind"].is_null()) // normal dependencies, not dev or build
                .map(|d| d["name"].as_str().unwrap().to_string())
                .collect();
            (
                p["name"].as_str().unwrap().to_string(),
                (dir.display().to_string(), deps),
            )
        })
        .collect()
}

/// The names of every package `name` is built with (normal dependencies, its own features).
fn closure(name: &str) -> Vec<String> {
    let out = cargo()
        .args([
            "tree", "-p", name, "-e", "normal", "--prefix", "none", "--format", "{p}",
        ])
        .output()
        .expect("run cargo tree");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(String::from))
        .collect()
}

#[test]
fn the_pure_crates_reach_no_ipc_os_real_time_or_file_format_crate() {
    let forbidden = [
        "iceoryx2",
        "libc",
        "r4-rt",
        "r4-config",
        "r4-log",
        "toml",
        "mcap",
        "memmap2",
    ];
    for pure in [
        "r4-model",
        "r4-plant",
        "r4-trajectory",
        "r4-control",
        "r4-metrics",
    ] {
        let deps = closure(pure);
        assert!(
            deps.iter().any(|d| d == pure),
            "cargo tree -p {pure} printed {deps:?}"
        );
        let bad: Vec<_> = deps
            .iter()
            .filter(|d| forbidden.contains(&d.as_str()))
            .collect();
        assert!(bad.is_empty(), "{pure} is pure but depends on {bad:?}");
    }
    // The tick protocol and the in-process simulation: the config's types, but no IPC, no OS
    // bindings, no real-time plumbing, no logs.
    let deps = closure("r4-stack");
    let bad: Vec<_> = deps
        .iter()
        .filter(|d| ["iceoryx2", "libc", "r4-rt", "r4-log", "mcap"].contains(&d.as_str()))
        .collect();
    assert!(bad.is_empty(), "r4-stack depends on {bad:?}");
}

#[test]
fn no_daemon_depends_on_a_daemon_and_no_tool_or_library_on_a_daemon_or_tool() {
    let ws = workspace();
    let in_dir = |dir: &str| -> Vec<&String> {
        ws.iter()
            .filter(|(_, (d, _))| d.starts_with(dir))
            .map(|(n, _)| n)
            .collect()
    };
    let daemons = in_dir("daemons/");
    let tools = in_dir("tools/");
    assert!(daemons.len() >= 4 && !tools.is_empty(), "{ws:?}");
    for (name, (dir, deps)) in &ws {
        let on_daemon: Vec<_> = deps.iter().filter(|d| daemons.contains(d)).collect();
        assert!(
            on_daemon.is_empty(),
            "{name} ({dir}) depends on the daemon(s) {on_daemon:?}"
        );
        if !dir.starts_with("tests") {
            let on_tool: Vec<_> = deps.iter().filter(|d| tools.contains(d)).collect();
            assert!(
                on_tool.is_empty(),
                "{name} ({dir}) depends on the tool(s) {on_tool:?}"
            );
        }
    }
}

/// Every `.rs` file under `dir`.
fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn node_roles_are_spelled_in_r4_bus_only() {
    let mut files = Vec::new();
    for d in ["daemons", "tools", "shared/r4-daemon", "shared/r4-log"] {
        sources(&root().join(d), &mut files);
    }
    let roles = [
        "driver",
        "trajgen",
        "logger",
        "driver-watch",
        "driver-control",
    ];
    let mut found = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        for (i, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or("");
            let bare = roles.iter().any(|r| {
                code.contains(&format!("is_alive(\"{r}\")"))
                    || code.contains(&format!("Bus::open(&a.common.namespace, \"{r}\")"))
                    || code.contains(&format!("Bus::open(&namespace, \"{r}\")"))
            }) || code.contains("\"controller/");
            if bare {
                found.push(format!("{}:{}: {}", f.display(), i + 1, line.trim()));
            }
        }
    }
    assert!(
        found.is_empty(),
        "roles spelled outside r4_bus::services::role:\n{}",
        found.join("\n")
    );
}

/// Orchestration code reads at a glance: no function in daemons/ or tools/ is longer than
/// `LIMIT` lines, from its `fn` line to its closing brace (rustfmt's layout, so the closing
/// brace is the first line after the `fn` line at the `fn`'s own indentation).
#[test]
fn no_function_in_the_daemons_or_tools_is_longer_than_about_80_lines() {
    const LIMIT: usize = 85;
    let mut files = Vec::new();
    for d in ["daemons", "tools"] {
        sources(&root().join(d), &mut files);
    }
    let mut long = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        for (i, line) in lines.iter().enumerate() {
            let code = line.trim_start();
            let indent = &line[..line.len() - code.len()];
            let is_fn = [
                "fn ",
                "pub fn ",
                "pub(crate) fn ",
                "async fn ",
                "unsafe fn ",
            ]
            .iter()
            .any(|p| code.starts_with(p));
            if !is_fn {
                continue;
            }
            // a declaration without a body (in a trait) ends with `;`
            let Some(open) = (i..lines.len()).find(|&j| {
                let l = lines[j].trim_end();
                l.ends_with('{') || l.ends_with(';')
            }) else {
                continue;
            };
            if lines[open].trim_end().ends_with(';') {
                continue;
            }
            let close = (open + 1..lines.len())
                .find(|&j| lines[j].trim_end() == format!("{indent}}}"))
                .unwrap_or(lines.len());
            let n = close - i + 1;
            if n > LIMIT {
                long.push(format!("{}:{}: {n} lines: {}", f.display(), i + 1, code));
            }
        }
    }
    assert!(
        long.is_empty(),
        "functions over {LIMIT} lines:\n{}",
        long.join("\n")
    );
}

/// The type arguments of every `Result<...>` in `code` (top-level commas split them), with the
/// byte offset of its `Result`. `std::result::Result` and `io::Result` count; `MyResult` does
/// not. An `->` inside (a closure type) is not a closing bracket.
fn result_types(code: &str) -> Vec<(usize, Vec<String>)> {
    let mut out = Vec::new();
    for (at, _) in code.match_indices("Result<") {
        if code[..at]
            .chars()
            .next_back()
            .is_some_and(|c| c.is_alphanumeric() || c == '_')
        {
            continue;
        }
        let body = &code[at + "Result<".len()..];
        let (mut angles, mut parens) = (1, 0);
        let (mut args, mut arg) = (Vec::new(), String::new());
        let mut prev = ' ';
        for c in body.chars() {
            match c {
                '<' => angles += 1,
                '>' if prev == '-' || prev == '=' => {}
                '>' => angles -= 1,
                '(' | '[' => parens += 1,
                ')' | ']' => parens -= 1,
                ';' | '{' => break, // not a type after all
                _ => {}
            }
            prev = c;
            if angles == 0 {
                args.push(arg.trim().to_string());
                out.push((at, args));
                break;
            }
            if c == ',' && angles == 1 && parens == 0 {
                args.push(std::mem::take(&mut arg).trim().to_string());
            } else {
                arg.push(c);
            }
        }
    }
    out
}

/// Errors are types: the libraries' are typed (thiserror), the binaries report theirs with
/// anyhow (context chains, printed on one line). No `Result<_, String>` in daemons/, tools/ or
/// shared/, so that a sentence never stands in for an error type again. tests/ is not scanned:
/// its helpers are test-only, and a test that fails with a sentence is fine.
#[test]
fn no_result_in_the_daemons_tools_or_libraries_has_a_string_error() {
    let mut files = Vec::new();
    for d in ["daemons", "tools", "shared"] {
        sources(&root().join(d), &mut files);
    }
    let mut found = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        // Code only: what follows `//` on a line is a comment or a doc.
        let code: Vec<&str> = text
            .lines()
            .map(|l| l.split("//").next().unwrap_or(""))
            .collect();
        let code = code.join("\n");
        for (at, args) in result_types(&code) {
            let error = args.get(1).map(|e| e.rsplit("::").next().unwrap_or(e));
            if args.len() == 2 && error == Some("String") {
                let line = code[..at].matches('\n').count() + 1;
                let rel = f.strip_prefix(root()).unwrap_or(f).display().to_string();
                found.push(format!("{rel}:{line}: Result<{}>", args.join(", ")));
            }
        }
    }
    assert!(
        found.is_empty(),
        "String errors (use a thiserror type in a library, anyhow in a binary):\n{}",
        found.join("\n")
    );
}

#[test]
fn the_string_error_scan_finds_what_it_should() {
    let code = "fn a() -> Result<Vec<String>, String> {}\n\
                fn b() -> io::Result<String> {}\n\
                fn c(f: impl Fn() -> u8) -> std::result::Result<(u8, String), std::string::String>;\n\
                fn d() -> MyResult<u8, String> {}";
    let found: Vec<_> = result_types(code).into_iter().map(|(_, a)| a).collect();
    assert_eq!(
        found,
        [
            vec!["Vec<String>", "String"],
            vec!["String"],
            vec!["(u8, String)", "std::string::String"],
        ]
    );
}
