//! `r4-pingpong`: round trips of one 256-byte sample between two processes.
//!
//! The process re-executes itself as the pong child, sends a ping, waits for the pong, and
//! repeats: first a warm-up (connections set up, caches and branch predictors warm), then the
//! measured round trips. Transports:
//!
//! - `iox-block`: iceoryx2 publish-subscribe plus an event; the waiting side blocks on the event.
//! - `iox-poll`: the same, waiting by r4-bus's poll-then-block (`--poll-us`, see `r4_bus::wait`).
//! - `uds`: a Unix-domain `SOCK_SEQPACKET` pair, what a user without shared memory would use.
//!
//! Each run uses its own namespace, so runs never cross. `--dma-latency` holds
//! /dev/cpu_dma_latency at 0 in both processes: CPU idle states dominate wake-up latency on
//! these machines, so every comparison must state this setting.

use std::fs::File;
use std::io::Write;
use std::process::{Child, Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::{Parser, ValueEnum};
use iceoryx2::prelude::ZeroCopySend;
use r4_bus::services::{Event, EventQos, Qos, Topic};
use r4_bus::{Bus, BusError, Flow, Notifier, Publisher, Waited, Waiter};

/// Sequence number that tells the pong process to exit.
const STOP: u64 = u64::MAX;
/// How long one round trip may take before the run is declared broken.
const ROUND_TRIP_TIMEOUT: Duration = Duration::from_secs(2);
/// How long the pong process may take to start and connect.
const STARTUP_TIMEOUT: Duration = Duration::from_secs(20);

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Transport {
    /// iceoryx2 publish-subscribe, blocking on an iceoryx2 event only.
    IoxBlock,
    /// iceoryx2 publish-subscribe, polling up to --poll-us before blocking.
    IoxPoll,
    /// A Unix-domain SOCK_SEQPACKET socket pair (blocking read and write).
    Uds,
}

impl Transport {
    fn label(self) -> &'static str {
        match self {
            Transport::IoxBlock => "iox-block",
            Transport::IoxPoll => "iox-poll",
            Transport::Uds => "uds",
        }
    }
}

#[derive(Parser, Debug)]
#[command(
    version,
    about = "Round trips of one 256-byte sample between two processes."
)]
struct Args {
    /// How the two processes talk.
    #[arg(value_enum)]
    transport: Transport,
    /// Poll window before blocking, µs (iox-poll only).
    #[arg(long, default_value_t = 20)]
    poll_us: u64,
    /// Measured round trips.
    #[arg(long, short = 'n', default_value_t = 100_000)]
    round_trips: usize,
    /// Round trips before measuring.
    #[arg(long, default_value_t = 5_000)]
    warmup: usize,
    /// Hold /dev/cpu_dma_latency at 0 in both processes (keeps CPUs out of deep idle states).
    #[arg(long)]
    dma_latency: bool,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// Internal: run as the pong child in this namespace.
    #[arg(long, hide = true)]
    pong_child: Option<String>,
    /// Internal: the pong child's end of the socket pair.
    #[arg(long, hide = true)]
    uds_fd: Option<i32>,
}

#[derive(serde::Serialize, Debug)]
struct Report {
    transport: &'static str,
    poll_us: u64,
    round_trips: usize,
    rt_per_s: f64,
    p50_ns: u64,
    p99_ns: u64,
    p999_ns: u64,
    max_ns: u64,
    dma_latency: bool,
}

/// The sample that travels; the same 256 bytes as r4's State.
#[repr(C)]
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[type_name("r4.pingpong.Ping.v1")]
struct Ping {
    seq: u64,
    body: [u64; 31],
}

#[repr(C)]
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[type_name("r4.pingpong.Pong.v1")]
struct Pong {
    seq: u64,
    body: [u64; 31],
}

const _: () = assert!(std::mem::size_of::<Ping>() == 256 && std::mem::size_of::<Pong>() == 256);

const PING_QOS: Qos = Qos {
    history_size: 0,
    subscriber_max_buffer_size: 4,
    max_publishers: 1,
    max_subscribers: 1,
    max_nodes: 2,
};
const EVENT_QOS: EventQos = EventQos {
    max_notifiers: 1,
    max_listeners: 1,
    max_nodes: 2,
};
const PING_READY: Event = Event {
    suffix: "pingpong/ping_ready",
    qos: EVENT_QOS,
};
const PONG_READY: Event = Event {
    suffix: "pingpong/pong_ready",
    qos: EVENT_QOS,
};

impl Topic for Ping {
    const SUFFIX: &'static str = "pingpong/ping";
    const QOS: Qos = PING_QOS;
    const READY: Option<Event> = Some(PING_READY);
}

impl Topic for Pong {
    const SUFFIX: &'static str = "pingpong/pong";
    const QOS: Qos = PING_QOS;
    const READY: Option<Event> = Some(PONG_READY);
}

fn main() -> ExitCode {
    let args = Args::parse();
    let result = match &args.pong_child {
        Some(ns) => pong(&args, ns),
        None => ping(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let who = if args.pong_child.is_some() {
                "r4-pingpong (pong)"
            } else {
                "r4-pingpong"
            };
            eprintln!("{who}: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// A failure, reported to the person who ran the measurement (with its causes).
type Failure = anyhow::Error;

fn poll_window(args: &Args) -> Duration {
    match args.transport {
        Transport::IoxPoll => Duration::from_micros(args.poll_us),
        _ => Duration::ZERO,
    }
}

/// Writes a 32-bit 0 to /dev/cpu_dma_latency; the request lasts while the file stays open.
fn hold_dma_latency(wanted: bool) -> Option<File> {
    if !wanted {
        return None;
    }
    let opened = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency");
    match opened.and_then(|mut f| f.write_all(&0i32.to_ne_bytes()).map(|()| f)) {
        Ok(f) => Some(f),
        Err(e) => {
            eprintln!(
                "r4-pingpong: warning: cannot hold /dev/cpu_dma_latency at 0 ({e}); measuring with \
                 CPU idle states enabled"
            );
            None
        }
    }
}

/// A namespace no other run uses: pid and clock.
fn unique_namespace() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("pp{}-{:x}", std::process::id(), nanos)
}

fn spawn_pong(args: &Args, ns: &str, uds_fd: Option<i32>) -> Result<Child, Failure> {
    let exe = std::env::current_exe()
        .context("cannot find this program's own path to start the pong process")?;
    let mut cmd = Command::new(exe);
    cmd.arg(
        args.transport
            .to_possible_value()
            .map(|v| v.get_name().to_string())
            .unwrap_or_default(),
    )
    .arg("--pong-child")
    .arg(ns)
    .arg("--poll-us")
    .arg(args.poll_us.to_string())
    .stdin(Stdio::null())
    .stdout(Stdio::null());
    if args.dma_latency {
        cmd.arg("--dma-latency");
    }
    if let Some(fd) = uds_fd {
        cmd.arg("--uds-fd").arg(fd.to_string());
    }
    cmd.spawn().context("cannot start the pong process")
}

fn ping(args: &Args) -> Result<(), Failure> {
    if args.round_trips == 0 {
        bail!("--round-trips must be at least 1");
    }
    let dma = hold_dma_latency(args.dma_latency);
    let measured = match args.transport {
        Transport::IoxBlock | Transport::IoxPoll => ping_iox(args)?,
        Transport::Uds => ping_uds(args)?,
    };
    let report = measured.report(args, dma.is_some());
    print_report(&report, args.json)
}

/// The measured round trips of one run: each one's duration in ns, and the time they took.
struct Measured {
    samples: Vec<u64>,
    elapsed: Duration,
}

impl Measured {
    /// The report of this run: rate, percentiles and the settings it ran with.
    fn report(self, args: &Args, dma_latency: bool) -> Report {
        let mut samples = self.samples;
        samples.sort_unstable();
        let pct = |p: f64| {
            samples[((p * samples.len() as f64).ceil() as usize).clamp(1, samples.len()) - 1]
        };
        Report {
            transport: args.transport.label(),
            poll_us: poll_window(args).as_micros() as u64,
            round_trips: samples.len(),
            rt_per_s: samples.len() as f64 / self.elapsed.as_secs_f64(),
            p50_ns: pct(0.50),
            p99_ns: pct(0.99),
            p999_ns: pct(0.999),
            max_ns: *samples.last().unwrap_or(&0),
            dma_latency,
        }
    }
}

/// Times `n` round trips, the `i`-th (from 0) one call of `round_trip(i)`.
fn measure(
    n: usize,
    mut round_trip: impl FnMut(u64) -> Result<(), Failure>,
) -> Result<Measured, Failure> {
    let mut samples = Vec::with_capacity(n);
    let started = Instant::now();
    for i in 0..n as u64 {
        let t = Instant::now();
        round_trip(i)?;
        samples.push(t.elapsed().as_nanos() as u64);
    }
    Ok(Measured {
        samples,
        elapsed: started.elapsed(),
    })
}

/// Prints the report as one JSON object or as a two-line table.
fn print_report(report: &Report, json: bool) -> Result<(), Failure> {
    if json {
        println!("{}", serde_json::to_string(report)?);
    } else {
        println!(
            "{:<10} {:>7} {:>11} {:>10} {:>9} {:>9} {:>9} {:>11} {:>11}",
            "transport",
            "poll_us",
            "round_trips",
            "rt/s",
            "p50_ns",
            "p99_ns",
            "p999_ns",
            "max_ns",
            "dma_latency"
        );
        println!(
            "{:<10} {:>7} {:>11} {:>10.0} {:>9} {:>9} {:>9} {:>11} {:>11}",
            report.transport,
            report.poll_us,
            report.round_trips,
            report.rt_per_s,
            report.p50_ns,
            report.p99_ns,
            report.p999_ns,
            report.max_ns,
            report.dma_latency
        );
    }
    Ok(())
}

/// The ping side of the iceoryx2 transports: publishes pings, waits for the matching pong.
struct IoxPinger {
    publisher: Publisher<Ping>,
    notifier: Notifier,
    waiter: Waiter<Pong>,
    ping: Ping,
}

impl IoxPinger {
    /// Opens the ping side's publisher, notifier and waiter on `bus`.
    fn new(bus: &Bus, args: &Args) -> Result<IoxPinger, BusError> {
        Ok(IoxPinger {
            publisher: bus.publisher::<Ping>()?,
            notifier: bus.notifier(PING_READY)?,
            waiter: bus.waiter::<Pong>(PING_QOS.subscriber_max_buffer_size, poll_window(args))?,
            ping: Ping {
                seq: 0,
                body: [0; 31],
            },
        })
    }

    /// Sends ping `seq`; true if its pong came back within `timeout`.
    fn round_trip(&mut self, seq: u64, timeout: Duration) -> Result<bool, BusError> {
        self.ping.seq = seq;
        self.publisher.send(&self.ping)?;
        self.notifier.notify()?;
        let w = self.waiter.wait_until(Instant::now() + timeout, |p| {
            if p.seq == seq {
                Flow::Done
            } else {
                Flow::Continue
            }
        })?;
        Ok(w == Waited::Done)
    }

    /// Handshake: the pong process needs time to start and connect; repeats the first ping
    /// until it answers. Returns the sequence number of the ping that was answered.
    fn handshake(&mut self, guard: &mut ChildGuard<'_>) -> Result<u64, Failure> {
        let t0 = Instant::now();
        let mut seq = 1;
        while !self.round_trip(seq, Duration::from_millis(50))? {
            if let Some(status) = guard.try_wait()? {
                bail!("the pong process exited early ({status})");
            }
            if t0.elapsed() > STARTUP_TIMEOUT {
                bail!("the pong process did not answer within 20 s");
            }
            seq += 1;
        }
        Ok(seq)
    }

    /// Tells the pong process to exit.
    fn stop(&mut self) -> Result<(), BusError> {
        self.ping.seq = STOP;
        self.publisher.send(&self.ping)?;
        self.notifier.notify()?;
        Ok(())
    }
}

/// Warm-up and measured round trips over iceoryx2 (`iox-block`, `iox-poll`).
fn ping_iox(args: &Args) -> Result<Measured, Failure> {
    let ns = unique_namespace();
    let bus = Bus::open(&ns, "pingpong/ping")?;
    let mut pinger = IoxPinger::new(&bus, args)?;
    let mut child = spawn_pong(args, &ns, None)?;
    let mut guard = ChildGuard(Some(&mut child));
    let mut seq = pinger.handshake(&mut guard)?;
    for _ in 0..args.warmup {
        seq += 1;
        if !pinger.round_trip(seq, ROUND_TRIP_TIMEOUT)? {
            bail!("no pong within {ROUND_TRIP_TIMEOUT:?} during warm-up");
        }
    }
    let measured = measure(args.round_trips, |i| {
        if !pinger.round_trip(seq + 1 + i, ROUND_TRIP_TIMEOUT)? {
            bail!("no pong within {ROUND_TRIP_TIMEOUT:?}");
        }
        Ok(())
    })?;
    pinger.stop()?;
    guard.finish()?;
    Ok(measured)
}

/// The ping side of the `uds` transport: the socket and the two 256-byte buffers.
struct UdsPinger {
    socket: Fd,
    msg: [u8; 256],
    reply: [u8; 256],
}

impl UdsPinger {
    /// Sends ping `seq` and reads its pong, which must carry the same number.
    fn round_trip(&mut self, seq: u64) -> Result<(), Failure> {
        self.msg[..8].copy_from_slice(&seq.to_ne_bytes());
        self.socket.send(&self.msg)?;
        self.socket.recv(&mut self.reply)?;
        if self.reply[..8] != self.msg[..8] {
            bail!("the pong process answered out of order");
        }
        Ok(())
    }

    /// Tells the pong process to exit.
    fn stop(&mut self) -> std::io::Result<()> {
        self.msg[..8].copy_from_slice(&STOP.to_ne_bytes());
        self.socket.send(&self.msg)
    }
}

/// Warm-up and measured round trips over a Unix-domain socket pair (`uds`).
fn ping_uds(args: &Args) -> Result<Measured, Failure> {
    let (mine, theirs) = socket_pair()?;
    let mut child = spawn_pong(args, "uds", Some(theirs.0))?;
    drop(theirs);
    let mut guard = ChildGuard(Some(&mut child));
    let mut pinger = UdsPinger {
        socket: mine,
        msg: [0; 256],
        reply: [0; 256],
    };
    for seq in 0..args.warmup as u64 {
        pinger.round_trip(seq)?;
    }
    let warmup = args.warmup as u64;
    let measured = measure(args.round_trips, |i| pinger.round_trip(warmup + i))?;
    pinger.stop()?;
    guard.finish()?;
    Ok(measured)
}

fn pong(args: &Args, ns: &str) -> Result<(), Failure> {
    // Die with the parent, so an interrupted run leaves no process behind.
    // SAFETY: prctl with PR_SET_PDEATHSIG takes a signal number, nothing else.
    unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) };
    let _dma = hold_dma_latency(args.dma_latency);
    match args.transport {
        Transport::IoxBlock | Transport::IoxPoll => {
            let bus = Bus::open(ns, "pingpong/pong")?;
            let mut publisher = bus.publisher::<Pong>()?;
            let notifier = bus.notifier(PONG_READY)?;
            let mut waiter =
                bus.waiter::<Ping>(PING_QOS.subscriber_max_buffer_size, poll_window(args))?;
            let mut pong = Pong {
                seq: 0,
                body: [0; 31],
            };
            loop {
                // Idle timeout: the parent waits at most ROUND_TRIP_TIMEOUT per round trip.
                match waiter.next(STARTUP_TIMEOUT)? {
                    Some(p) if p.seq == STOP => return Ok(()),
                    Some(p) => {
                        pong.seq = p.seq;
                        publisher.send(&pong)?;
                        notifier.notify()?;
                    }
                    None => bail!("no ping for 20 s; giving up"),
                }
            }
        }
        Transport::Uds => {
            let fd = args.uds_fd.context("the uds pong process needs --uds-fd")?;
            let socket = Fd(fd);
            let mut buf = [0u8; 256];
            loop {
                let n = socket.recv(&mut buf)?;
                if n == 0 || buf[..8] == STOP.to_ne_bytes() {
                    return Ok(());
                }
                socket.send(&buf[..n])?;
            }
        }
    }
}

/// Kills and reaps the pong child unless [`ChildGuard::finish`] saw it exit by itself.
struct ChildGuard<'a>(Option<&'a mut Child>);

impl ChildGuard<'_> {
    fn try_wait(&mut self) -> Result<Option<std::process::ExitStatus>, Failure> {
        match self.0.as_mut() {
            Some(c) => Ok(c.try_wait()?),
            None => Ok(None),
        }
    }

    /// Waits for the child to exit after STOP.
    fn finish(&mut self) -> Result<(), Failure> {
        if let Some(c) = self.0.take() {
            let status = c.wait()?;
            if !status.success() {
                bail!("the pong process failed ({status})");
            }
        }
        Ok(())
    }
}

impl Drop for ChildGuard<'_> {
    fn drop(&mut self) {
        if let Some(c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// An owned socket descriptor.
struct Fd(i32);

impl Fd {
    fn send(&self, buf: &[u8]) -> std::io::Result<()> {
        // SAFETY: buf is valid for buf.len() bytes.
        let n = unsafe { libc::send(self.0, buf.as_ptr().cast(), buf.len(), 0) };
        if n < 0 {
            Err(std::io::Error::last_os_error())
        } else {
            Ok(())
        }
    }

    fn recv(&self, buf: &mut [u8]) -> std::io::Result<usize> {
        // SAFETY: buf is valid for buf.len() bytes.
        let n = unsafe { libc::recv(self.0, buf.as_mut_ptr().cast(), buf.len(), 0) };
        if n < 0 {
            Err(std::io::Error::last_os_error())
        } else {
            Ok(n as usize)
        }
    }
}

impl Drop for Fd {
    fn drop(&mut self) {
        // SAFETY: the descriptor is owned by this value.
        unsafe { libc::close(self.0) };
    }
}

/// A SOCK_SEQPACKET pair; the second end is inheritable by the child.
fn socket_pair() -> Result<(Fd, Fd), Failure> {
    let mut fds = [0i32; 2];
    // SAFETY: fds has room for the two descriptors.
    let r = unsafe {
        libc::socketpair(
            libc::AF_UNIX,
            libc::SOCK_SEQPACKET | libc::SOCK_CLOEXEC,
            0,
            fds.as_mut_ptr(),
        )
    };
    if r != 0 {
        bail!(
            "cannot create a Unix socket pair: {}",
            std::io::Error::last_os_error()
        );
    }
    let (mine, theirs) = (Fd(fds[0]), Fd(fds[1]));
    // SAFETY: clears close-on-exec on a descriptor we own, so the child inherits it.
    if unsafe { libc::fcntl(theirs.0, libc::F_SETFD, 0) } != 0 {
        bail!(
            "cannot pass the socket to the pong process: {}",
            std::io::Error::last_os_error()
        );
    }
    Ok((mine, theirs))
}
