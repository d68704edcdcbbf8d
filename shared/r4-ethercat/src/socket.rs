//! A raw AF_PACKET socket bound to one interface for EtherCAT's ethertype 0x88A4: the
//! network driver under ethercrab on the driver's control thread. Sends and receives whole
//! Ethernet frames from caller-owned buffers; waits with poll(2) up to a deadline.

use std::io;
use std::time::Instant;

/// EtherCAT's ethertype.
pub const ETHERTYPE: u16 = 0x88A4;

pub struct RawSocket {
    fd: i32,
}

impl RawSocket {
    /// Opens and binds the socket. Needs CAP_NET_RAW.
    pub fn open(interface: &str) -> io::Result<RawSocket> {
        let proto = (ETHERTYPE).to_be() as i32;
        // SAFETY: plain socket(2); the result is checked.
        let fd = unsafe {
            libc::socket(
                libc::AF_PACKET,
                libc::SOCK_RAW | libc::SOCK_NONBLOCK | libc::SOCK_CLOEXEC,
                proto,
            )
        };
        if fd < 0 {
            let e = io::Error::last_os_error();
            let hint = if e.raw_os_error() == Some(libc::EPERM) {
                " (a raw socket needs CAP_NET_RAW: run as root, or give the driver the \
                 capability as its systemd unit does)"
            } else {
                ""
            };
            return Err(io::Error::new(e.kind(), format!("raw socket: {e}{hint}")));
        }
        let s = RawSocket { fd };
        let index = if_index(interface)?;
        let addr = libc::sockaddr_ll {
            sll_family: libc::AF_PACKET as u16,
            sll_protocol: ETHERTYPE.to_be(),
            sll_ifindex: index,
            sll_hatype: 0,
            sll_pkttype: 0,
            sll_halen: 0,
            sll_addr: [0; 8],
        };
        // SAFETY: `addr` is a valid sockaddr_ll of the size given.
        let r = unsafe {
            libc::bind(
                fd,
                (&addr as *const libc::sockaddr_ll).cast(),
                std::mem::size_of::<libc::sockaddr_ll>() as libc::socklen_t,
            )
        };
        if r < 0 {
            return Err(io::Error::last_os_error());
        }
        // Our own outgoing frames are not echoed back to us (ethercrab would ignore them by
        // their source address anyway); leaving them out halves the frames to read.
        let one: libc::c_int = 1;
        // SAFETY: setsockopt with an int option; failure only costs the echo.
        unsafe {
            libc::setsockopt(
                fd,
                libc::SOL_PACKET,
                libc::PACKET_IGNORE_OUTGOING,
                (&one as *const libc::c_int).cast(),
                std::mem::size_of::<libc::c_int>() as libc::socklen_t,
            );
            // Frames skip the qdisc: lower latency, and nothing is queued behind other traffic.
            libc::setsockopt(
                fd,
                libc::SOL_PACKET,
                libc::PACKET_QDISC_BYPASS,
                (&one as *const libc::c_int).cast(),
                std::mem::size_of::<libc::c_int>() as libc::socklen_t,
            );
        }
        Ok(s)
    }

    pub fn send(&self, frame: &[u8]) -> io::Result<usize> {
        // SAFETY: `frame` is a valid buffer of its length.
        let n = unsafe { libc::send(self.fd, frame.as_ptr().cast(), frame.len(), 0) };
        if n < 0 {
            Err(io::Error::last_os_error())
        } else {
            Ok(n as usize)
        }
    }

    /// Receives one frame into `buf`, waiting until `deadline` at most. `Ok(None)`: nothing
    /// came in time.
    pub fn recv(&self, buf: &mut [u8], deadline: Instant) -> io::Result<Option<usize>> {
        self.recv_spinning(buf, deadline, Instant::now())
    }

    /// As [`recv`](Self::recv), but polls without blocking until `spin_until` first: a
    /// blocking wake-up costs tens of µs on these machines, a frame's round trip about as much.
    pub fn recv_spinning(
        &self,
        buf: &mut [u8],
        deadline: Instant,
        spin_until: Instant,
    ) -> io::Result<Option<usize>> {
        loop {
            // SAFETY: `buf` is a valid writable buffer of its length.
            let n = unsafe { libc::recv(self.fd, buf.as_mut_ptr().cast(), buf.len(), 0) };
            if n >= 0 {
                return Ok(Some(n as usize));
            }
            let e = io::Error::last_os_error();
            if e.raw_os_error() != Some(libc::EAGAIN) && e.kind() != io::ErrorKind::Interrupted {
                return Err(e);
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            if now < spin_until {
                std::hint::spin_loop();
                continue;
            }
            let left = deadline - now;
            let ts = libc::timespec {
                tv_sec: left.as_secs() as libc::time_t,
                tv_nsec: left.subsec_nanos() as libc::c_long,
            };
            let mut pfd = libc::pollfd {
                fd: self.fd,
                events: libc::POLLIN,
                revents: 0,
            };
            // SAFETY: one valid pollfd; ppoll with a relative timeout and no signal mask.
            unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
        }
    }
}

impl Drop for RawSocket {
    fn drop(&mut self) {
        // SAFETY: the fd is ours and closed once.
        unsafe { libc::close(self.fd) };
    }
}

fn if_index(name: &str) -> io::Result<i32> {
    let c = std::ffi::CString::new(name)
        .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "interface name has a NUL"))?;
    // SAFETY: a valid NUL-terminated string.
    let i = unsafe { libc::if_nametoindex(c.as_ptr()) };
    if i == 0 {
        Err(io::Error::new(
            io::ErrorKind::NotFound,
            format!("no network interface `{name}` here (see `ip link`)"),
        ))
    } else {
        Ok(i as i32)
    }
}
