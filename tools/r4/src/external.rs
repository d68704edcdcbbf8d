//! `r4 NAME ARGS...` for a NAME that is no subcommand of r4: the program `r4-NAME` beside this
//! binary, or else on PATH, replaces this process with ARGS (its exit status and signals are
//! its own, as if it had been started directly). Without such a program, clap's usual error.

use std::ffi::{OsStr, OsString};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};

/// Runs `r4-NAME` for `args` = [NAME, ARGS...]; returns only on failure. `cli` is r4's command,
/// for the error of a name that is nothing.
pub fn run(args: &[OsString], cli: impl FnOnce() -> clap::Command) -> anyhow::Result<()> {
    let name = args.first().map(OsString::as_os_str).unwrap_or_default();
    let Some(program) = program_name(name).and_then(|p| find(&p)) else {
        // no such subcommand: clap says so (and exits), as for any unknown subcommand
        let why = format!("unrecognized subcommand '{}'", name.to_string_lossy());
        cli()
            .error(clap::error::ErrorKind::InvalidSubcommand, why)
            .exit();
    };
    let e = std::process::Command::new(&program).args(&args[1..]).exec();
    Err(anyhow::anyhow!("cannot run {}: {e}", program.display()))
}

/// `r4-NAME`, for a NAME of lowercase letters, digits and dashes only (never a path).
fn program_name(name: &OsStr) -> Option<String> {
    let name = name.to_str()?;
    let plain = !name.is_empty()
        && !name.starts_with('-')
        && name
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-');
    plain.then(|| format!("r4-{name}"))
}

/// `program` beside this executable, or in a folder of PATH.
fn find(program: &str) -> Option<PathBuf> {
    let beside = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(|d| d.join(program)));
    let on_path: Vec<PathBuf> = std::env::var_os("PATH")
        .map(|p| std::env::split_paths(&p).map(|d| d.join(program)).collect())
        .unwrap_or_default();
    beside.into_iter().chain(on_path).find(|p| executable(p))
}

fn executable(p: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    std::fs::metadata(p).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Only a plain name becomes a program's name: no path, no option, nothing empty.
    #[test]
    fn only_a_plain_name_names_a_program() {
        assert_eq!(
            program_name(OsStr::new("foxglove")).as_deref(),
            Some("r4-foxglove")
        );
        assert_eq!(
            program_name(OsStr::new("bench-2")).as_deref(),
            Some("r4-bench-2")
        );
        for bad in ["", "../x", "a/b", "-x", "Foxglove", "x y"] {
            assert_eq!(program_name(OsStr::new(bad)), None, "{bad}");
        }
    }
}
