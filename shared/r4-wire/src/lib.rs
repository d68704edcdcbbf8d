//! A virtual EtherCAT wire for tests and demos: a network namespace `r4e-<tag>` holding one
//! end of a veth pair (`r4s-<tag>`, where the emulator serves), the other end (`r4m-<tag>`,
//! the master's) staying in the caller's namespace. Both ends are up, without IPv6 where the
//! kernel allows it (so the kernel sends nothing of its own on them), and `lo` is up in the
//! namespace. Dropping the wire deletes the namespace, which deletes the veth pair with it.
//!
//! Made with iproute2's `ip`; needs root (CAP_NET_ADMIN).

use std::ffi::OsStr;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};

/// The longest tag: interface names are at most 15 bytes and "r4m-" takes 4.
pub const MAX_TAG: usize = 11;

#[derive(Debug)]
pub struct VirtualWire {
    namespace: String,
    master: String,
    sim: String,
    /// What has been made so far (for a partial cleanup).
    made_namespace: bool,
    made_veth: bool,
}

/// Why a wire could not be made.
#[derive(Debug, thiserror::Error)]
pub enum WireError {
    #[error(
        "wire tag {0:?}: 1 to {MAX_TAG} characters of a-z, 0-9 and '-' (interface names are at \
         most 15 bytes)"
    )]
    BadTag(String),
    #[error("needs root (CAP_NET_ADMIN) to create a network namespace")]
    NotRoot,
    #[error("cannot run `ip` (iproute2): {0}")]
    NoIp(#[source] std::io::Error),
    #[error("`ip {command}` failed: {stderr}")]
    Ip { command: String, stderr: String },
}

fn ip(args: &[&str]) -> Result<(), WireError> {
    let out = Command::new("ip")
        .args(args)
        .stdin(Stdio::null())
        .output()
        .map_err(WireError::NoIp)?;
    if out.status.success() {
        return Ok(());
    }
    Err(WireError::Ip {
        command: args.join(" "),
        stderr: String::from_utf8_lossy(&out.stderr).trim().to_string(),
    })
}

fn base36(mut n: u64) -> String {
    const DIGITS: &[u8] = b"0123456789abcdefghijklmnopqrstuvwxyz";
    let mut s = Vec::new();
    loop {
        s.push(DIGITS[(n % 36) as usize]);
        n /= 36;
        if n == 0 {
            break;
        }
    }
    s.reverse();
    String::from_utf8(s).unwrap_or_default()
}

impl VirtualWire {
    /// A tag no other wire of this machine has now: this process's id and a counter, base 36.
    pub fn unique_tag() -> String {
        static NEXT: AtomicU32 = AtomicU32::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        format!("{}x{}", base36(std::process::id() as u64), base36(n as u64))
    }

    /// Makes the namespace and the veth pair for `tag` (1 to 11 of `a-z`, `0-9`, `-`).
    pub fn create(tag: &str) -> Result<VirtualWire, WireError> {
        let ok = (1..=MAX_TAG).contains(&tag.len())
            && tag
                .bytes()
                .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-');
        if !ok {
            return Err(WireError::BadTag(tag.to_string()));
        }
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            return Err(WireError::NotRoot);
        }
        let mut w = VirtualWire {
            namespace: format!("r4e-{tag}"),
            master: format!("r4m-{tag}"),
            sim: format!("r4s-{tag}"),
            made_namespace: false,
            made_veth: false,
        };
        w.build()?; // on error, Drop removes what was made
        Ok(w)
    }

    fn build(&mut self) -> Result<(), WireError> {
        let (ns, m, s) = (
            self.namespace.clone(),
            self.master.clone(),
            self.sim.clone(),
        );
        ip(&["netns", "add", &ns])?;
        self.made_namespace = true;
        ip(&["link", "add", &m, "type", "veth", "peer", "name", &s])?;
        self.made_veth = true;
        ip(&["link", "set", &s, "netns", &ns])?;
        // No IPv6 (router solicitations, DAD): best effort, a kernel without IPv6 has none.
        let _ = std::fs::write(format!("/proc/sys/net/ipv6/conf/{m}/disable_ipv6"), "1");
        let _ = Command::new("ip")
            .args(["netns", "exec", &ns, "sh", "-c"])
            .arg(format!("echo 1 > /proc/sys/net/ipv6/conf/{s}/disable_ipv6"))
            .stderr(Stdio::null())
            .status();
        ip(&["link", "set", &m, "up"])?;
        ip(&["-n", &ns, "link", "set", &s, "up"])?;
        ip(&["-n", &ns, "link", "set", "lo", "up"])?;
        Ok(())
    }

    /// The namespace, `r4e-<tag>`.
    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// The master's end in the caller's namespace, `r4m-<tag>`.
    pub fn master_interface(&self) -> &str {
        &self.master
    }

    /// The emulator's end inside the namespace, `r4s-<tag>`.
    pub fn sim_interface(&self) -> &str {
        &self.sim
    }

    /// The command prefix that runs a program inside the namespace:
    /// `ip netns exec r4e-<tag>` (the program's own pid: `ip` execs it).
    pub fn exec_prefix(&self) -> Vec<String> {
        ["ip", "netns", "exec", &self.namespace]
            .iter()
            .map(|s| s.to_string())
            .collect()
    }

    /// A [`Command`] for `program` inside the namespace (add its arguments to it).
    pub fn command(&self, program: impl AsRef<OsStr>) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.namespace]).arg(program);
        c
    }
}

impl Drop for VirtualWire {
    fn drop(&mut self) {
        if self.made_namespace {
            // Deleting the namespace deletes the veth end in it, and so the pair.
            let _ = ip(&["netns", "del", &self.namespace]);
        }
        if self.made_veth {
            // Left over only when it never moved into the namespace.
            let _ = Command::new("ip")
                .args(["link", "del", &self.master])
                .stderr(Stdio::null())
                .status();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tags_fit_interface_names() {
        let t = VirtualWire::unique_tag();
        assert!(t.len() <= MAX_TAG, "{t}");
        assert_ne!(t, VirtualWire::unique_tag());
        assert_eq!(base36(0), "0");
        assert_eq!(base36(36 * 36 - 1), "zz");
    }

    #[test]
    fn bad_tags_are_refused_before_anything_is_made() {
        for bad in ["", "twelve-chars", "Upper", "a/b"] {
            let e = VirtualWire::create(bad).unwrap_err();
            assert!(matches!(e, WireError::BadTag(_)), "{bad:?}: {e}");
            assert!(e.to_string().contains("wire tag"), "{bad:?}: {e}");
        }
    }
}
