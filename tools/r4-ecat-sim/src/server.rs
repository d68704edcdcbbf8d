//! The emulator's process: the segment built from the robot's configuration, served on a raw
//! socket, with the control socket, the capture and the stop signals.

use std::io::Write;
use std::os::fd::AsRawFd;
use std::os::unix::net::UnixDatagram;
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Context, bail};
use r4_config::ConfigSource;
use r4_plant::SimPlant;

use crate::control::{self, Request};
use crate::pcap::Pcap;
use crate::rawsock::RawSocket;
use crate::segment::{Segment, Verdict};

/// What the command line asks for.
#[derive(Clone, Debug, Default)]
pub struct Options {
    pub interface: String,
    pub config: Option<PathBuf>,
    pub scenario: String,
    pub slaves: usize,
    pub pcap: Option<PathBuf>,
    pub control: Option<PathBuf>,
    /// Fault requests carried out before the first frame.
    pub at_start: Vec<Request>,
    /// Fault requests carried out once the physics has stepped so many times, in step order.
    pub scheduled: Vec<(u64, Request)>,
    /// Real-time settings of the serving thread (none by default).
    pub realtime: r4_rt::setup::RtConfig,
}

/// The segment of the configured robot: its `[ethercat]` joints, the scenario's plant.
pub fn build_segment(o: &Options) -> anyhow::Result<Segment> {
    let source = ConfigSource::open(o.config.clone())?;
    let robot = source.robot()?;
    let ethercat = robot.ethercat.with_context(|| {
        format!(
            "the robot configuration ({}) has no [ethercat] table: the drives' joints come from it",
            source.origin("robot", "robot.toml")
        )
    })?;
    let scenario = source.scenario(&o.scenario, &robot)?;
    let plant = SimPlant::new(scenario.plant_params(&robot))
        .with_context(|| format!("scenario {}", o.scenario))?;
    let mut seg = Segment::new(o.slaves, ethercat.joints(), plant)?;
    seg.wire_estop(ethercat.estop_input);
    let presses = o.at_start.iter().chain(o.scheduled.iter().map(|(_, r)| r));
    if ethercat.estop_input.is_none()
        && let Some(r) = presses.into_iter().find(|r| r.is_estop())
    {
        bail!(
            "`{r}`: the robot configuration ({}) wires no emergency-stop input ([ethercat] \
             estop_input)",
            source.origin("robot", "robot.toml")
        );
    }
    for r in &o.at_start {
        control::apply(&mut seg, *r).context("at start")?;
    }
    Ok(seg)
}

struct Server {
    seg: Segment,
    sock: RawSocket,
    control: Option<(UnixDatagram, PathBuf)>,
    pcap: Option<Pcap<std::io::BufWriter<std::fs::File>>>,
    start: Instant,
    last_flush: Instant,
    /// `Options::scheduled`, reversed: the next one is last.
    scheduled: Vec<(u64, Request)>,
}

fn open_control(path: &PathBuf) -> anyhow::Result<UnixDatagram> {
    if path.exists() {
        // A stale socket of an earlier run; anything else is not ours to remove.
        let meta = std::fs::symlink_metadata(path)?;
        use std::os::unix::fs::FileTypeExt;
        if !meta.file_type().is_socket() {
            bail!("--control {}: exists and is no socket", path.display());
        }
        let _ = std::fs::remove_file(path);
    }
    let s = UnixDatagram::bind(path)
        .with_context(|| format!("cannot bind the control socket {}", path.display()))?;
    s.set_nonblocking(true)?;
    Ok(s)
}

/// Runs until SIGTERM or SIGINT; the capture is flushed before it returns.
pub fn run(o: &Options) -> anyhow::Result<()> {
    let seg = build_segment(o)?;
    r4_rt::signals::install()?;
    let pcap = o.pcap.as_deref().map(Pcap::create).transpose()?;
    let control = match &o.control {
        Some(p) => Some((open_control(p)?, p.clone())),
        None => None,
    };
    let sock = RawSocket::open(&o.interface)?;
    let rt = r4_rt::setup::RtSetup::apply(&o.realtime);
    for (item, why) in rt.report().refusals() {
        eprintln!("r4-ecat-sim: {item} refused: {why}");
    }
    let mut out = std::io::stdout();
    let _ = writeln!(
        out,
        "r4-ecat-sim: ready on {} ({} drives)",
        o.interface,
        seg.len()
    );
    let _ = out.flush();
    let mut s = Server {
        seg,
        sock,
        control,
        pcap,
        start: Instant::now(),
        last_flush: Instant::now(),
        scheduled: o.scheduled.iter().rev().copied().collect(),
    };
    let result = s.serve();
    if let Some(p) = &mut s.pcap {
        p.flush().context("writing the capture")?;
    }
    if let Some((_, path)) = &s.control {
        let _ = std::fs::remove_file(path);
    }
    if let Some(e) = &s.seg.plant_error {
        eprintln!("r4-ecat-sim: the plant stopped: {e}");
    }
    result
}

impl Server {
    fn now_us(&self) -> u64 {
        self.start.elapsed().as_micros() as u64
    }

    fn serve(&mut self) -> anyhow::Result<()> {
        let mut buf = vec![0u8; 9216];
        while !r4_rt::signals::stop_requested() {
            self.wait_readable();
            while let Some(n) = self
                .sock
                .receive(&mut buf)
                .with_context(|| format!("receiving on {}", "the raw socket"))?
            {
                self.frame(&mut buf[..n])?;
            }
            self.control_requests();
            self.seg.poll(self.now_us());
            if self.last_flush.elapsed() > Duration::from_millis(200) {
                if let Some(p) = &mut self.pcap {
                    p.flush().context("writing the capture")?;
                }
                self.last_flush = Instant::now();
            }
        }
        Ok(())
    }

    /// Waits up to 1 ms for a frame or a control datagram (a signal ends the wait early).
    fn wait_readable(&self) {
        let pollfd = |fd| libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let mut fds = [pollfd(self.sock.as_raw_fd()), pollfd(-1)];
        let n = match &self.control {
            Some((c, _)) => {
                fds[1] = pollfd(c.as_raw_fd());
                2
            }
            None => 1,
        };
        // SAFETY: `fds` outlives the call and `n` of its entries are valid.
        unsafe {
            libc::poll(fds.as_mut_ptr(), n as libc::nfds_t, 1);
        }
    }

    fn frame(&mut self, f: &mut [u8]) -> anyhow::Result<()> {
        let record = |p: &mut Option<Pcap<_>>, f: &[u8]| -> anyhow::Result<()> {
            match p {
                Some(p) => p
                    .record(f, SystemTime::now())
                    .context("writing the capture"),
                None => Ok(()),
            }
        };
        record(&mut self.pcap, f)?;
        while let Some(&(step, r)) = self.scheduled.last() {
            if self.seg.stats.steps < step {
                break;
            }
            self.scheduled.pop();
            match control::apply(&mut self.seg, r) {
                Ok(_) => eprintln!("r4-ecat-sim: after step {step}: {r}"),
                Err(e) => eprintln!(
                    "r4-ecat-sim: after step {step}: {r} refused: {}",
                    r4_rt::report::sentence(e.as_ref())
                ),
            }
        }
        let now = self.now_us();
        if self.seg.process(f, now) == Verdict::Reply {
            if let Err(e) = self.sock.send(f) {
                eprintln!("r4-ecat-sim: sending a frame failed: {e}");
            }
            record(&mut self.pcap, f)?;
        }
        Ok(())
    }

    fn control_requests(&mut self) {
        let Some((c, _)) = &self.control else { return };
        let mut buf = [0u8; 512];
        while let Ok((n, from)) = c.recv_from(&mut buf) {
            let text = String::from_utf8_lossy(&buf[..n]);
            let reply = control::parse(&text).and_then(|r| control::apply(&mut self.seg, r));
            let reply =
                reply.unwrap_or_else(|e| format!("error: {}", r4_rt::report::sentence(e.as_ref())));
            if let Some(path) = from.as_pathname() {
                let _ = c.send_to(reply.as_bytes(), path);
            }
        }
    }
}

/// `--echo`: every EtherCAT frame straight back, its source address marked as a slave marks
/// it; until SIGTERM or SIGINT.
pub fn echo(interface: &str) -> anyhow::Result<()> {
    r4_rt::signals::install()?;
    let sock = RawSocket::open(interface)?;
    let mut out = std::io::stdout();
    let _ = writeln!(out, "r4-ecat-sim: ready on {interface} (echo)");
    let _ = out.flush();
    let mut buf = vec![0u8; 9216];
    while !r4_rt::signals::stop_requested() {
        let mut fd = libc::pollfd {
            fd: sock.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd for the duration of the call.
        unsafe { libc::poll(&mut fd, 1, 100) };
        while let Some(n) = sock
            .receive(&mut buf)
            .with_context(|| format!("receiving on {interface}"))?
        {
            if n >= 14 {
                buf[6] |= 0x02;
                let _ = sock.send(&buf[..n]);
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A copy of the shipped configuration folder without its `estop_input` line.
    fn config_without_estop() -> PathBuf {
        let shipped = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config");
        let dir = std::env::temp_dir().join(format!("r4-ecat-sim-noestop-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let ok = std::process::Command::new("cp")
            .arg("-r")
            .arg(&shipped)
            .arg(&dir)
            .status()
            .expect("run cp")
            .success();
        assert!(ok, "copy {}", shipped.display());
        let robot = dir.join("robot.toml");
        let body = std::fs::read_to_string(&robot).unwrap();
        let line = "estop_input = { slave = 0, bit = 16 }\n";
        assert!(
            body.contains(line),
            "the shipped robot.toml wires the e-stop"
        );
        std::fs::write(&robot, body.replacen(line, "", 1)).unwrap();
        dir
    }

    #[test]
    fn an_estop_is_refused_at_start_when_no_input_is_wired() {
        let shipped = Options {
            scenario: r4_config::DEFAULT_SCENARIO.into(),
            slaves: 4,
            scheduled: vec![(2000, Request::Estop)],
            ..Default::default()
        };
        let mut seg = build_segment(&shipped).expect("the shipped robot.toml wires the e-stop");
        assert_eq!(control::apply(&mut seg, Request::Estop).unwrap(), "ok");
        assert!(
            seg.status().contains("estop=pressed@0:16"),
            "{}",
            seg.status()
        );
        let dir = config_without_estop();
        let bare = Options {
            config: Some(dir.clone()),
            ..shipped.clone()
        };
        let e = format!("{:#}", build_segment(&bare).err().expect("refused"));
        assert!(
            e.contains("`estop`") && e.contains("estop_input") && e.contains("robot.toml"),
            "{e}"
        );
        let fine = Options {
            scheduled: vec![(10, Request::Drop(1))],
            ..bare
        };
        let seg = build_segment(&fine).expect("no e-stop asked for: fine");
        assert!(!seg.status().contains("estop="), "{}", seg.status());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
