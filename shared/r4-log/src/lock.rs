//! One writer per log file: the writer opens each file it writes without truncating it, takes
//! an exclusive `flock` on it, and only then empties it, so a second logger given the same
//! file is refused before it touches a byte, with the first logger's pid when `/proc/locks`
//! tells it. The writer keeps its first file locked for its whole life (across rotation), so a
//! second logger started on the same numbered name is refused at start too.

use std::fs::File;
use std::os::unix::fs::MetadataExt;
use std::os::unix::io::AsRawFd;
use std::path::Path;

/// Why a log file could not be taken.
#[derive(Debug)]
pub enum LockError {
    Open(std::io::Error),
    /// Another open file holds the lock; the pid of its process, if known.
    Held(Option<u32>),
}

/// Opens `path` for writing (created if absent), locked for this writer alone, emptied.
pub fn open_locked(path: &Path) -> Result<File, LockError> {
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .map_err(LockError::Open)?;
    // SAFETY: flock on a file descriptor this function owns; no memory is passed.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        let e = std::io::Error::last_os_error();
        if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
            let ino = file.metadata().map(|m| m.ino()).ok();
            return Err(LockError::Held(ino.and_then(holder)));
        }
        return Err(LockError::Open(e));
    }
    // (a device, `--out /dev/null`, has no length to cut)
    if file.metadata().is_ok_and(|m| m.is_file()) {
        file.set_len(0).map_err(LockError::Open)?;
    }
    Ok(file)
}

/// The pid holding a `flock` on inode `ino`, from `/proc/locks`
/// (`1: FLOCK  ADVISORY  WRITE 4242 08:01:123456 0 EOF`).
fn holder(ino: u64) -> Option<u32> {
    let locks = std::fs::read_to_string("/proc/locks").ok()?;
    locks.lines().find_map(|l| {
        let f: Vec<&str> = l.split_whitespace().collect();
        let here =
            f.get(1) == Some(&"FLOCK") && f.get(5)?.rsplit(':').next()?.parse::<u64>().ok()? == ino;
        if here { f.get(4)?.parse().ok() } else { None }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_writer_is_refused_with_the_first_ones_pid() {
        let dir = std::env::temp_dir().join(format!("r4-log-lock-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.mcap");
        std::fs::write(&p, b"old").unwrap();
        let first = open_locked(&p).unwrap();
        assert_eq!(
            std::fs::metadata(&p).unwrap().len(),
            0,
            "emptied once locked"
        );
        std::fs::write(&p, b"kept").unwrap();
        match open_locked(&p) {
            Err(LockError::Held(pid)) => assert_eq!(pid, Some(std::process::id())),
            other => panic!("{other:?}"),
        }
        assert_eq!(
            std::fs::read(&p).unwrap(),
            b"kept",
            "the refused writer emptied nothing"
        );
        drop(first);
        open_locked(&p).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
