//! Lists the repository's `config/` for the binaries to embed (src/lib.rs, `mod embedded`):
//! robot.toml and every `controllers/*.toml` and `scenarios/*.toml`, sorted by name, so that a
//! file added there is embedded with no list to edit.

use std::fmt::Write;
use std::path::{Path, PathBuf};

fn main() {
    let config = Path::new(&std::env::var("CARGO_MANIFEST_DIR").unwrap()).join("../../config");
    let mut out = String::new();
    let robot = config.join("robot.toml");
    println!("cargo:rerun-if-changed={}", robot.display());
    writeln!(
        out,
        "pub const ROBOT: &str = include_str!({:?});",
        path(&robot)
    )
    .unwrap();
    for (kind, konst) in [("controllers", "CONTROLLERS"), ("scenarios", "SCENARIOS")] {
        let dir = config.join(kind);
        println!("cargo:rerun-if-changed={}", dir.display());
        let mut files: Vec<(String, PathBuf)> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .map(|p| (p.file_stem().unwrap().to_str().unwrap().to_string(), p))
            .collect();
        files.sort();
        writeln!(out, "pub const {konst}: &[(&str, &str)] = &[").unwrap();
        for (name, p) in files {
            writeln!(out, "    ({name:?}, include_str!({:?})),", path(&p)).unwrap();
        }
        writeln!(out, "];").unwrap();
    }
    let dest = Path::new(&std::env::var("OUT_DIR").unwrap()).join("embedded.rs");
    std::fs::write(dest, out).unwrap();
}

fn path(p: &Path) -> String {
    p.canonicalize()
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .display()
        .to_string()
}
