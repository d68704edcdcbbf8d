//! An AF_PACKET raw socket bound to one interface for ethertype 0x88A4, non-blocking. Frames
//! the socket itself sent are skipped on receive (the kernel loops them back to packet
//! sockets).

use std::ffi::CString;
use std::io;
use std::os::fd::{AsRawFd, RawFd};

use anyhow::{Context, anyhow};

use crate::frame::ETHERTYPE;

/// `PACKET_IGNORE_OUTGOING` (Linux 4.20+), not in every libc crate release.
const PACKET_IGNORE_OUTGOING: libc::c_int = 23;

pub struct RawSocket {
    fd: RawFd,
}

impl RawSocket {
    /// Opens and binds the socket on `interface`.
    pub fn open(interface: &str) -> anyhow::Result<RawSocket> {
        let name = CString::new(interface)
            .map_err(|_| anyhow!("interface name {interface:?} has a NUL byte"))?;
        // SAFETY: plain syscalls on values we own; the fd is closed on drop.
        let index = unsafe { libc::if_nametoindex(name.as_ptr()) };
        if index == 0 {
            return Err(io::Error::last_os_error())
                .with_context(|| format!("no network interface {interface}"));
        }
        let fd = unsafe {
            libc::socket(
                libc::AF_PACKET,
                libc::SOCK_RAW | libc::SOCK_NONBLOCK | libc::SOCK_CLOEXEC,
                ETHERTYPE.to_be() as libc::c_int,
            )
        };
        if fd < 0 {
            return Err(io::Error::last_os_error())
                .context("cannot open a raw socket (AF_PACKET; needs root or CAP_NET_RAW)");
        }
        let sock = RawSocket { fd };
        // SAFETY: a zeroed sockaddr_ll is valid; the fields set are the documented ones.
        let rc = unsafe {
            let mut sa: libc::sockaddr_ll = std::mem::zeroed();
            sa.sll_family = libc::AF_PACKET as u16;
            sa.sll_protocol = ETHERTYPE.to_be();
            sa.sll_ifindex = index as i32;
            libc::bind(
                fd,
                &sa as *const libc::sockaddr_ll as *const libc::sockaddr,
                std::mem::size_of::<libc::sockaddr_ll>() as libc::socklen_t,
            )
        };
        if rc != 0 {
            return Err(io::Error::last_os_error())
                .with_context(|| format!("cannot bind the raw socket to {interface}"));
        }
        let one: libc::c_int = 1;
        // Best effort: older kernels refuse it, and receive() filters those frames anyway.
        unsafe {
            libc::setsockopt(
                fd,
                libc::SOL_PACKET,
                PACKET_IGNORE_OUTGOING,
                &one as *const libc::c_int as *const libc::c_void,
                std::mem::size_of::<libc::c_int>() as libc::socklen_t,
            );
        }
        Ok(sock)
    }

    /// The next frame that arrived on the interface, if any (never blocks).
    pub fn receive(&self, buf: &mut [u8]) -> io::Result<Option<usize>> {
        loop {
            // SAFETY: `buf` and `sa` outlive the call; the lengths are theirs.
            let (n, outgoing) = unsafe {
                let mut sa: libc::sockaddr_ll = std::mem::zeroed();
                let mut len = std::mem::size_of::<libc::sockaddr_ll>() as libc::socklen_t;
                let n = libc::recvfrom(
                    self.fd,
                    buf.as_mut_ptr() as *mut libc::c_void,
                    buf.len(),
                    0,
                    &mut sa as *mut libc::sockaddr_ll as *mut libc::sockaddr,
                    &mut len,
                );
                (n, sa.sll_pkttype == libc::PACKET_OUTGOING)
            };
            if n < 0 {
                let e = io::Error::last_os_error();
                return match e.kind() {
                    io::ErrorKind::WouldBlock => Ok(None),
                    io::ErrorKind::Interrupted => continue,
                    _ => Err(e),
                };
            }
            if !outgoing {
                return Ok(Some(n as usize));
            }
        }
    }

    pub fn send(&self, frame: &[u8]) -> io::Result<()> {
        // SAFETY: `frame` outlives the call.
        let n = unsafe {
            libc::send(
                self.fd,
                frame.as_ptr() as *const libc::c_void,
                frame.len(),
                0,
            )
        };
        if n < 0 {
            return Err(io::Error::last_os_error());
        }
        if n as usize != frame.len() {
            return Err(io::Error::other(format!(
                "sent {n} of {} bytes",
                frame.len()
            )));
        }
        Ok(())
    }
}

impl AsRawFd for RawSocket {
    fn as_raw_fd(&self) -> RawFd {
        self.fd
    }
}

impl Drop for RawSocket {
    fn drop(&mut self) {
        // SAFETY: the fd is ours and closed once.
        unsafe {
            libc::close(self.fd);
        }
    }
}
