//! The emulated EtherCAT segment (`r4 run --backend ethercat-emulated`): a virtual EtherCAT wire (a network namespace with one
//! end of a veth pair) and the emulated segment (`r4-ecat-sim`) serving it from inside the
//! namespace, so the driver's real EtherCAT backend drives the simulated robot through real
//! frames. Everything made here is removed when the segment is dropped (the emulator, a member
//! of the run's child group, is stopped with the other children before that).

use std::io::BufRead;
use std::path::Path;
use std::process::Stdio;
use std::sync::mpsc;
use std::time::Duration;

use r4_child::ChildGroup;
use r4_wire::VirtualWire;

use crate::Error;

/// How long the emulator may take to bind its socket and say so.
const READY_TIMEOUT: Duration = Duration::from_secs(20);

pub struct EmulatedSegment {
    wire: VirtualWire,
}

/// What the emulator is started with.
pub struct SegmentArgs<'a> {
    pub scenario: &'a str,
    pub config_dir: Option<&'a Path>,
    pub pcap: Option<&'a Path>,
    /// Passed through to r4-ecat-sim (fault injection: `--slaves 3`, `--control PATH`, …).
    pub extra: &'a [String],
    /// Real time: the CPU the driver's control thread is pinned to (the emulator takes
    /// another) — the emulated drives then answer at SCHED_FIFO priority, as hardware would
    /// whatever the PC runs.
    pub realtime_beside_cpu: Option<Option<usize>>,
}

/// The emulator's SCHED_FIFO priority in real-time runs (chosen: below the driver's 80, above
/// every normal process, the busy-polling controller among them).
const EMULATOR_FIFO_PRIORITY: u8 = 70;

/// Starts r4-ecat-sim at the far end of `wire` as a member of `group`; returns once it serves.
pub fn spawn_emulator(
    wire: &VirtualWire,
    bin_dir: &Path,
    a: &SegmentArgs,
    group: &mut ChildGroup,
) -> Result<(), Error> {
    let path = bin_dir.join("r4-ecat-sim");
    let mut cmd = wire.command(&path);
    cmd.args([
        "--interface",
        wire.sim_interface(),
        "--scenario",
        a.scenario,
    ]);
    if let Some(d) = a.config_dir {
        cmd.arg("--config").arg(d);
    }
    if let Some(p) = a.pcap {
        cmd.arg("--pcap").arg(p);
    }
    if let Some(driver_cpu) = a.realtime_beside_cpu {
        cmd.args(["--sched-fifo-priority", &EMULATOR_FIFO_PRIORITY.to_string()]);
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        if let Some(c) = driver_cpu.filter(|_| n > 1) {
            cmd.args(["--cpu", &((c + 1) % n).to_string()]);
        }
    }
    cmd.args(a.extra);
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let child = group
        .spawn("r4-ecat-sim", &mut cmd)
        .map_err(Error::io(format!(
            "cannot start r4-ecat-sim ({})",
            path.display()
        )))?;
    let (Some(out), Some(err)) = (child.take_stdout(), child.take_stderr()) else {
        return Err(Error::Refused(
            "r4-ecat-sim has no standard output or error".into(),
        ));
    };
    let (ready_tx, ready) = mpsc::channel();
    std::thread::spawn(move || {
        // The first line says it serves; the rest (none expected) goes to our stderr.
        for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
            if line.starts_with("r4-ecat-sim: ready") {
                let _ = ready_tx.send(());
            } else {
                eprintln!("{line}");
            }
        }
    });
    let (serving, last_rx) = forward_stderr(err);
    match ready.recv_timeout(READY_TIMEOUT) {
        Ok(()) => {
            serving.store(true, std::sync::atomic::Ordering::Relaxed);
            drop(last_rx);
            Ok(())
        }
        Err(mpsc::RecvTimeoutError::Disconnected) => {
            let status = child.wait_for(Duration::from_secs(5));
            let why = last_rx
                .recv_timeout(Duration::from_secs(5))
                .map(|l| l.trim_start_matches("r4-ecat-sim: ").to_string())
                .unwrap_or_else(|_| "it said nothing".into());
            let status = status.map_or("still running".into(), |s| s.to_string());
            Err(Error::Refused(format!(
                "the EtherCAT emulator r4-ecat-sim exited at start ({status}): {why}"
            )))
        }
        Err(mpsc::RecvTimeoutError::Timeout) => Err(Error::Refused(format!(
            "r4-ecat-sim did not come up on {} within {} s",
            wire.sim_interface(),
            READY_TIMEOUT.as_secs()
        ))),
    }
}

/// Forwards the emulator's stderr to ours, but for the last line before it serves (set the
/// flag once it does): if it exits then, that line (its error) comes through the channel, to
/// be the run's error, printed once.
fn forward_stderr(
    err: std::process::ChildStderr,
) -> (
    std::sync::Arc<std::sync::atomic::AtomicBool>,
    mpsc::Receiver<String>,
) {
    let (last_tx, last_rx) = mpsc::channel::<String>();
    let serving = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let serves = serving.clone();
    std::thread::spawn(move || {
        let mut held: Option<String> = None;
        for line in std::io::BufReader::new(err).lines().map_while(Result::ok) {
            if let Some(h) = held.take() {
                eprintln!("{h}");
            }
            if serves.load(std::sync::atomic::Ordering::Relaxed) {
                eprintln!("{line}");
            } else {
                held = Some(line);
            }
        }
        if let Some(h) = held {
            // nobody listens once the run is under way: then it is printed here
            if let Err(mpsc::SendError(h)) = last_tx.send(h) {
                eprintln!("{h}");
            }
        }
    });
    (serving, last_rx)
}

/// Refuses without root, saying why.
pub fn require_root() -> Result<(), Error> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Err(Error::Refused(
            "the emulated EtherCAT segment needs root: it creates a network namespace \
             and a veth pair (CAP_NET_ADMIN) and the master opens a raw socket on it \
             (CAP_NET_RAW); run it with sudo, or use --backend sim"
                .into(),
        ));
    }
    Ok(())
}

impl EmulatedSegment {
    /// Makes the wire and starts the emulator in `group`; returns once it serves.
    pub fn start(
        bin_dir: &Path,
        a: &SegmentArgs,
        group: &mut ChildGroup,
    ) -> Result<EmulatedSegment, Error> {
        require_root()?;
        let wire = VirtualWire::create(&VirtualWire::unique_tag())?;
        spawn_emulator(&wire, bin_dir, a, group)?;
        Ok(EmulatedSegment { wire })
    }

    /// The interface the driver's EtherCAT master opens.
    pub fn master_interface(&self) -> &str {
        self.wire.master_interface()
    }
}
