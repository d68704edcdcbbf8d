//! Embeds the Debian package's list of files (Cargo.toml, `[package.metadata.deb] assets`) into
//! `r4 install`, so the package and the installer install the same files: one list, read by
//! cargo-deb and by this script. Writes `$OUT_DIR/assets.rs`, the constant `ASSETS`: one
//! `Asset` per file (its destination in the package, its mode, and either the name of a
//! binary built next to `r4` or the file's text, embedded), globs expanded as cargo-deb does
//! for the patterns used (one `*` in a file name).

use std::fmt::Write;
use std::path::{Path, PathBuf};

/// cargo-deb's prefix for the files cargo builds (replaced by the real target folder).
const BUILT: &str = "target/release/";

fn main() {
    let dir = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("CARGO_MANIFEST_DIR"));
    println!("cargo::rerun-if-changed=Cargo.toml");
    let manifest: toml::Table = std::fs::read_to_string(dir.join("Cargo.toml"))
        .expect("read Cargo.toml")
        .parse()
        .expect("parse Cargo.toml");
    let assets = manifest["package"]["metadata"]["deb"]["assets"]
        .as_array()
        .expect("[package.metadata.deb] assets is an array");
    let mut out = String::from("const ASSETS: &[Asset] = &[\n");
    for a in assets {
        let fields: Vec<&str> = a
            .as_array()
            .map(|f| f.iter().filter_map(|s| s.as_str()).collect())
            .unwrap_or_default();
        let [source, dest, mode] = fields[..] else {
            panic!("an asset is [source, destination, mode], not {a}");
        };
        let mode = u32::from_str_radix(mode, 8).expect("an octal mode");
        for (from, to) in expand(&dir, source, dest) {
            let what = match from.strip_prefix(BUILT) {
                Some(name) => format!("Source::Built({name:?})"),
                None => {
                    let path = dir.join(&from);
                    assert!(path.is_file(), "{} is not a file", path.display());
                    format!(
                        "Source::Text(include_str!({:?}))",
                        path.display().to_string()
                    )
                }
            };
            writeln!(
                out,
                "    Asset {{ source: {from:?}, dest: {to:?}, mode: 0o{mode:o}, what: {what} }},"
            )
            .unwrap();
        }
    }
    out.push_str("];\n");
    let out_dir = PathBuf::from(std::env::var_os("OUT_DIR").expect("OUT_DIR"));
    std::fs::write(out_dir.join("assets.rs"), out).expect("write assets.rs");
}

/// The (source, destination) of each file an asset stands for: a destination ending in `/` is
/// a folder the file goes into under its own name; a `*` in the source's file name matches
/// every file of that folder with the same beginning and end, in name order.
fn expand(dir: &Path, source: &str, dest: &str) -> Vec<(String, String)> {
    let into = |name: &str| {
        if dest.ends_with('/') {
            format!("{dest}{name}")
        } else {
            dest.to_string()
        }
    };
    let (folder, name) = source.rsplit_once('/').unwrap_or(("", source));
    let Some((head, tail)) = name.split_once('*') else {
        assert!(
            !source.contains(['?', '[']),
            "build.rs expands only `*`: {source}"
        );
        return vec![(source.to_string(), into(name))];
    };
    assert!(
        !tail.contains('*') && dest.ends_with('/') && !folder.contains('*'),
        "build.rs expands one `*` in a file name, into a folder: {source} → {dest}"
    );
    let path = dir.join(folder);
    println!("cargo::rerun-if-changed={}", path.display());
    let mut names: Vec<String> = std::fs::read_dir(&path)
        .unwrap_or_else(|e| panic!("read {}: {e}", path.display()))
        .filter_map(|e| e.ok())
        .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.len() >= head.len() + tail.len() && n.starts_with(head) && n.ends_with(tail))
        .collect();
    names.sort();
    assert!(!names.is_empty(), "{source} matches no file");
    names
        .iter()
        .map(|n| (format!("{folder}/{n}"), into(n)))
        .collect()
}
