//! `r4-ecat-sim`: serves an emulated EtherCAT segment on a network interface (see the
//! library's documentation and `--help`).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use r4_ecat_sim::control::Request;
use r4_ecat_sim::server::{self, Options};

/// An emulated EtherCAT segment: CiA 402 drives (CST) whose motors are the joints of the
/// simulated R4. Prints `r4-ecat-sim: ready on IF (N drives)` once it serves; stops on
/// SIGTERM/SIGINT (exit 0, the capture complete).
#[derive(Parser, Debug)]
#[command(name = "r4-ecat-sim", version)]
struct Args {
    /// The network interface to serve (e.g. the far end of a veth pair).
    #[arg(long)]
    interface: String,
    /// Configuration folder (robot.toml, scenarios/); absent: the built-in configuration.
    #[arg(long)]
    config: Option<PathBuf>,
    /// The scenario whose plant the drives move.
    #[arg(long, default_value = r4_config::DEFAULT_SCENARIO)]
    scenario: String,
    /// How many drives the segment has (fewer than the joints: a slave missing).
    #[arg(long, default_value_t = 4)]
    slaves: usize,
    /// Capture every frame received and sent (classic pcap, Ethernet).
    #[arg(long)]
    pcap: Option<PathBuf>,
    /// Unix datagram socket taking one fault command per datagram (answers "ok" or an error):
    /// drop N | fault SLAVE CODE | link-down SLAVE | link-up SLAVE | never-op SLAVE |
    /// allow-op SLAVE | estop | estop-release | status.
    #[arg(long)]
    control: Option<PathBuf>,
    /// Drop (do not answer) the first N frames.
    #[arg(long, value_name = "N")]
    drop: Option<u64>,
    /// A drive faulted from the start: SLAVE:CODE (e.g. 1:0x2310). Repeatable.
    #[arg(long, value_name = "SLAVE:CODE")]
    fault: Vec<String>,
    /// The link into SLAVE is down from the start. Repeatable.
    #[arg(long, value_name = "SLAVE")]
    link_down: Vec<usize>,
    /// SLAVE refuses SAFE-OP → OP (AL status code 0x0019). Repeatable.
    #[arg(long, value_name = "SLAVE")]
    never_op: Vec<usize>,
    /// A control command carried out once the physics has stepped STEP times, before the next
    /// process-data frame, e.g. `--at 3000:link-down:2`, `--at 3000:fault:1:0x2310` or
    /// `--at 2000:estop` (words separated by ':'). Deterministic in lockstep. Repeatable. (The
    /// physics does not step while the drives are stopped: a release is for the control
    /// socket.)
    #[arg(long, value_name = "STEP:COMMAND")]
    at: Vec<String>,
    /// Serve at this SCHED_FIFO priority (1-99): drives answer in microseconds, whatever else
    /// the machine runs; an emulator sharing a core with busy-polling processes needs it for a
    /// real-time 10 kHz run.
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=99))]
    sched_fifo_priority: Option<u8>,
    /// Serve on this CPU only.
    #[arg(long)]
    cpu: Option<usize>,
    /// No segment: send every EtherCAT frame back at once, unchanged but for the source
    /// address's locally administered bit (what the first slave sets). The raw-socket
    /// ping-pong peer that `r4 bench` sets beside the segment's process-data round trip.
    #[arg(long)]
    echo: bool,
}

fn scheduled(a: &Args) -> anyhow::Result<Vec<(u64, Request)>> {
    let mut out = Vec::new();
    for s in &a.at {
        out.push(r4_ecat_sim::control::parse_at(s, a.slaves)?);
    }
    out.sort_by_key(|(step, _)| *step);
    Ok(out)
}

fn requests(a: &Args) -> anyhow::Result<Vec<Request>> {
    let mut out = Vec::new();
    if let Some(n) = a.drop {
        out.push(Request::Drop(n));
    }
    for f in &a.fault {
        let (slave, code) = f
            .split_once(':')
            .with_context(|| format!("--fault {f}: expected SLAVE:CODE"))?;
        out.push(r4_ecat_sim::control::parse(&format!(
            "fault {slave} {code}"
        ))?);
    }
    out.extend(a.link_down.iter().map(|&s| Request::LinkDown(s)));
    out.extend(a.never_op.iter().map(|&s| Request::NeverOp(s)));
    Ok(out)
}

fn main() -> ExitCode {
    let a = Args::parse();
    if a.echo {
        return match server::echo(&a.interface) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("r4-ecat-sim: {}", r4_rt::report::sentence(e.as_ref()));
                ExitCode::FAILURE
            }
        };
    }
    let run = requests(&a).and_then(|at_start| {
        let scheduled = scheduled(&a)?;
        server::run(&Options {
            interface: a.interface.clone(),
            config: a.config.clone(),
            scenario: a.scenario.clone(),
            slaves: a.slaves,
            pcap: a.pcap.clone(),
            control: a.control.clone(),
            at_start,
            scheduled,
            realtime: r4_rt::setup::RtConfig {
                sched_fifo_priority: a.sched_fifo_priority,
                cpu: a.cpu,
                lock_memory: a.sched_fifo_priority.is_some(),
                ..Default::default()
            },
        })
    });
    match run {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("r4-ecat-sim: {}", r4_rt::report::sentence(e.as_ref()));
            ExitCode::FAILURE
        }
    }
}
