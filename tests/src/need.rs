//! What a test needs of the machine: root, or a tool. A test that lacks one fails, naming
//! what is missing and the command that provides it (`bash tools/test.sh` installs every tool
//! the tests use); it never prints a skip and passes.

use std::path::PathBuf;

/// The command that sets up every tool the tests use, as README says.
pub const SETUP: &str = "bash tools/test.sh --setup-only (as root)";

/// Whether this process runs as root.
pub fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() == 0 }
}

/// Fails the test unless it runs as root; `what` says what needs root.
pub fn root(what: &str) {
    assert!(
        is_root(),
        "this test needs root ({what}): run the tests as root, as README's test command does \
         (bash tools/test.sh as root)"
    );
}

/// Finds `cmd` on PATH or in the sbin folders (which a non-login PATH may lack).
pub fn which(cmd: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path)
        .chain(["/usr/sbin", "/sbin"].map(PathBuf::from))
        .map(|d| d.join(cmd))
        .find(|p| p.is_file())
}

/// `cmd`'s path; fails the test when it is not installed, naming its Debian package.
pub fn tool(cmd: &str, package: &str) -> PathBuf {
    which(cmd).unwrap_or_else(|| {
        panic!("this test needs `{cmd}` (Debian package {package}), which is not installed: {SETUP} installs it")
    })
}
