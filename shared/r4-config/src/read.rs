//! The one reader of configuration files: every file a path, a name or a folder leads to
//! (robot.toml, controllers, scenarios, a Zenoh configuration) is read here, and only if it
//! is a regular file (after following symlinks) of at most [`MAX_CONFIG_BYTES`]. A device
//! (`/dev/zero`, `/dev/urandom`), a FIFO, a socket or a folder is refused with a sentence
//! naming the file, before a byte is read; the file is opened with `O_NONBLOCK`, so a FIFO
//! swapped in between the check and the open cannot hang it either, and at most one byte
//! past the bound is ever read (a file that grows while read is refused too).

use std::io::Read;
use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
use std::path::Path;

use crate::ConfigError;

/// `O_NONBLOCK` of Linux on the architectures r4 runs on (the same value on each), written here
/// so that this crate binds no OS crate (r4-stack, a pure crate's user, depends on it).
#[cfg(any(
    target_arch = "x86_64",
    target_arch = "aarch64",
    target_arch = "x86",
    target_arch = "arm",
    target_arch = "riscv64"
))]
const O_NONBLOCK: i32 = 0o4000;

/// The largest configuration file read: 1 MiB. The shipped files are a few kB each; a larger
/// file is not a configuration (a log, a device, a mistake) and is refused unread.
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// What a file that is not a regular file is, for the refusal.
fn kind(t: std::fs::FileType) -> Option<&'static str> {
    if t.is_file() {
        None
    } else if t.is_dir() {
        Some("a folder")
    } else if t.is_fifo() {
        Some("a FIFO (named pipe)")
    } else if t.is_char_device() {
        Some("a character device")
    } else if t.is_block_device() {
        Some("a block device")
    } else if t.is_socket() {
        Some("a socket")
    } else {
        Some("not a regular file")
    }
}

/// Why a file of these metadata is not read, if it is not.
fn refusal(meta: &std::fs::Metadata) -> Option<String> {
    if let Some(k) = kind(meta.file_type()) {
        return Some(format!(
            "is {k}: a configuration is read only from a regular file"
        ));
    }
    (meta.len() > MAX_CONFIG_BYTES).then(|| too_big(meta.len()))
}

fn too_big(len: u64) -> String {
    format!(
        "is {len} bytes, more than a configuration file may have ({MAX_CONFIG_BYTES} bytes, \
         1 MiB)"
    )
}

/// Reads the configuration file `path` (see the module's text); errors name the file.
pub fn read_config_file(path: &Path) -> Result<String, ConfigError> {
    let refuse = |message: String| ConfigError {
        file: path.display().to_string(),
        key: None,
        message,
    };
    let meta = std::fs::metadata(path).map_err(|e| refuse(format!("cannot be read: {e}")))?;
    if let Some(why) = refusal(&meta) {
        return Err(refuse(why));
    }
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(O_NONBLOCK)
        .open(path)
        .map_err(|e| refuse(format!("cannot be read: {e}")))?;
    let meta = file
        .metadata()
        .map_err(|e| refuse(format!("cannot be read: {e}")))?;
    if let Some(why) = refusal(&meta) {
        return Err(refuse(why));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    (&mut file)
        .take(MAX_CONFIG_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| refuse(format!("cannot be read: {e}")))?;
    if bytes.len() as u64 > MAX_CONFIG_BYTES {
        return Err(refuse(too_big(bytes.len() as u64)));
    }
    String::from_utf8(bytes).map_err(|e| refuse(format!("is not UTF-8 text: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn message(path: &Path) -> String {
        read_config_file(path).unwrap_err().to_string()
    }

    #[test]
    fn refuses_devices_fifos_and_folders_at_once() {
        for (p, what) in [
            ("/dev/zero", "character device"),
            ("/dev/urandom", "character device"),
            ("/tmp", "folder"),
        ] {
            let m = message(Path::new(p));
            assert!(m.contains(p) && m.contains(what), "{p}: {m}");
        }
        let dir = std::env::temp_dir().join(format!("r4-config-read-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let fifo = dir.join("fifo.toml");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        let _ = std::fs::remove_file(&fifo);
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let link = dir.join("link.toml");
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
        // A FIFO with no writer would block a plain open or read forever.
        assert!(message(&fifo).contains("FIFO"));
        assert!(message(&link).contains("character device"));
        let big = dir.join("big.toml");
        std::fs::write(&big, vec![b'#'; MAX_CONFIG_BYTES as usize + 1]).unwrap();
        assert!(message(&big).contains("more than a configuration file may have"));
        let ok = dir.join("ok.toml");
        std::fs::write(&ok, vec![b'#'; MAX_CONFIG_BYTES as usize]).unwrap();
        assert_eq!(
            read_config_file(&ok).unwrap().len(),
            MAX_CONFIG_BYTES as usize
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
