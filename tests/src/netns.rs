//! Two network namespaces joined by a veth pair, made by a test and removed when dropped: two
//! machines on one wire, for what crosses a network (r4-bridge over Zenoh). They share the
//! file system and /dev/shm, so processes in both still see one iceoryx2 bus: a remote client
//! must not use it, and does not (it only talks Zenoh).

use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};

/// One side: its namespace, its veth end and its address.
pub struct Side {
    pub netns: String,
    pub veth: String,
    pub ip: String,
}

pub struct NetPair {
    pub a: Side,
    pub b: Side,
}

fn ip(args: &[&str]) {
    let out = Command::new("ip")
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("ip {}: {e} (iproute2 must be installed)", args.join(" ")));
    assert!(
        out.status.success(),
        "ip {} failed (these tests need root): {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

impl Default for NetPair {
    fn default() -> NetPair {
        NetPair::new()
    }
}

impl NetPair {
    /// Namespaces `r4t<pid>-<n>a` and `…b`, veth ends of ≤ 15 characters, 10.<n>.<pid>.1/.2.
    pub fn new() -> NetPair {
        static N: AtomicU32 = AtomicU32::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let pid = std::process::id();
        let tag = format!("{}{}", pid % 100_000, n);
        let side = |s: &str, host: u32| Side {
            netns: format!("r4t{tag}{s}"),
            veth: format!("r4v{tag}{s}"),
            ip: format!("10.{}.{}.{host}", 100 + n % 100, pid % 250),
        };
        let (a, b) = (side("a", 1), side("b", 2));
        for s in [&a, &b] {
            let _ = Command::new("ip").args(["netns", "del", &s.netns]).output();
            ip(&["netns", "add", &s.netns]);
            ip(&["-n", &s.netns, "link", "set", "lo", "up"]);
        }
        ip(&[
            "-n", &a.netns, "link", "add", &a.veth, "type", "veth", "peer", "name", &b.veth,
            "netns", &b.netns,
        ]);
        for s in [&a, &b] {
            ip(&[
                "-n",
                &s.netns,
                "addr",
                "add",
                &format!("{}/24", s.ip),
                "dev",
                &s.veth,
            ]);
            ip(&["-n", &s.netns, "link", "set", &s.veth, "up"]);
        }
        NetPair { a, b }
    }

    /// `program args…` run inside `side`'s namespace (`ip netns exec` execs it in place, so the
    /// child is the program itself).
    pub fn command(side: &Side, program: &Path, args: &[&str]) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &side.netns])
            .arg(program)
            .args(args)
            .stdin(Stdio::null());
        c
    }

    /// Takes side a's end of the wire down (`false`) or up again.
    pub fn set_link(&self, up: bool) {
        let state = if up { "up" } else { "down" };
        ip(&["-n", &self.a.netns, "link", "set", &self.a.veth, state]);
    }
}

impl Drop for NetPair {
    fn drop(&mut self) {
        for s in [&self.a, &self.b] {
            let _ = Command::new("ip").args(["netns", "del", &s.netns]).output();
        }
    }
}
