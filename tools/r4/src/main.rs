//! `r4`: the user's entry point. Thin: it parses arguments and wires the shared crates together.
//! A subcommand it does not know, `r4 NAME ARGS...`, runs the program `r4-NAME` found beside
//! this binary (then on PATH) with ARGS, as git and cargo do: `r4 foxglove` is `r4-foxglove`.

use std::ffi::OsString;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, CommandFactory, Parser, Subcommand};

/// Counts allocations per thread, so `r4 bench` can tell that a measured loop made none.
#[global_allocator]
static ALLOC: r4_rt::alloc_counter::CountingAlloc = r4_rt::alloc_counter::CountingAlloc::new();

mod bench;
mod bench_controllers;
mod bench_ethercat;
mod external;
mod kin;
mod monitor;
mod ops;
mod param;
mod plot;
mod remote;
mod remote_probe;
mod replay;
mod report;
mod run;
mod safety;
mod schema;
mod sim;

#[derive(Parser)]
#[command(
    name = "r4",
    version,
    about = "r4: a real-time control stack for the R4 parallel robot",
    allow_external_subcommands = true,
    after_help = "Other commands are programs beside r4: `r4 NAME ...` runs r4-NAME ... \
                  (r4 foxglove: serve a running stack to Foxglove)."
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

/// Options shared by every command that loads configuration.
#[derive(Args, Clone, Debug)]
pub struct ConfigArgs {
    /// A folder laid out like the repository's config/ (robot.toml, controllers/, scenarios/);
    /// without it the built-in defaults are used.
    #[arg(long, env = "R4_CONFIG_DIR", global = true)]
    pub config_dir: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run a scenario in one process (the reference simulation) and print its metrics.
    Sim(sim::SimArgs),
    /// Kinematics of R4: inverse, forward, and the inverse Jacobian.
    Kin(kin::KinArgs),
    /// Run a scenario on the multi-process stack (driver, trajectory generator, controllers).
    Run(run::RunArgs),
    /// The running driver's state, counters and controllers.
    Status(ops::StatusArgs),
    /// Activate a standby controller at the next tick boundary (make before break).
    Swap(ops::SwapArgs),
    /// Stop the robot through the safety supervisor (latched until `r4 reset`).
    Stop(safety::StopArgs),
    /// Clear a safety stop (refused while its cause persists); the driver then holds the pose
    /// until a controller is activated (`r4 swap NAME`).
    Reset(safety::ResetArgs),
    /// A running controller's live gains: list, get, set (at a tick boundary, optionally ramped).
    Param(param::ParamArgs),
    /// Measure everything: in-process, transport, stack (lockstep, real time), swaps.
    Bench(bench::BenchArgs),
    /// The metrics of `r4 sim` recomputed from logs, per controller segment, side by side.
    Report(report::ReportArgs),
    /// A log's recorded ticks through another controller's law, open loop: the torques it would
    /// have commanded against the applied ones, per joint; --out writes them beside the log's.
    Replay(replay::ReplayArgs),
    /// PNG figures from logs: tracking errors, motor torques, M̂_tot (the paper's figures).
    Plot(plot::PlotArgs),
    /// Watch a running stack live (terminal UI, or one line per second with --plain).
    Monitor(monitor::MonitorArgs),
    /// The bus for foreign languages: every sample's layout, the services and their QoS.
    Schema(schema::SchemaArgs),
    /// A cell's bridge measured on the control PC: status latency local → remote, ticks lost
    /// on the way, the bridge's CPU share and bandwidth (BENCHMARKS.md "Many cells").
    RemoteProbe(remote_probe::ProbeArgs),
    /// `r4 NAME ARGS...`: the program r4-NAME.
    #[command(external_subcommand)]
    External(Vec<OsString>),
}

/// A failure whose JSON object (with `error` and the command's figures) the command printed
/// itself: main says it on stderr and prints no second object.
#[derive(Debug)]
pub struct JsonReported(pub String);

impl std::fmt::Display for JsonReported {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for JsonReported {}

/// An error and its causes on one line, as `r4` prints it at exit and in its JSON reports.
pub(crate) fn sentence(e: &anyhow::Error) -> String {
    r4_rt::report::sentence(e.as_ref())
}

fn main() -> ExitCode {
    // A closed pipe ends `r4` quietly, as it ends any Unix tool (`r4 status | head -1`):
    // Rust ignores SIGPIPE, so println! would panic on the EPIPE instead.
    // SAFETY: restoring a signal's default disposition before any thread exists.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    let cli = Cli::parse();
    let json = cli.cmd.json();
    let result = match cli.cmd {
        Cmd::Sim(a) => sim::main(a),
        Cmd::Kin(a) => kin::main(a),
        Cmd::Run(a) => run::main(a),
        Cmd::Status(a) => ops::status(a),
        Cmd::Swap(a) => ops::swap(a),
        Cmd::Stop(a) => safety::stop(a),
        Cmd::Reset(a) => safety::reset(a),
        Cmd::Param(a) => param::main(a),
        Cmd::External(args) => external::run(&args, Cli::command),
        Cmd::Bench(a) => bench::main(a),
        Cmd::Report(a) => report::main(a),
        Cmd::Replay(a) => replay::main(a),
        Cmd::Plot(a) => plot::main(a),
        Cmd::Monitor(a) => monitor::main(a),
        Cmd::Schema(a) => schema::main(a),
        Cmd::RemoteProbe(a) => remote_probe::main(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let why = sentence(&e);
            eprintln!("r4: {why}");
            let stopped = e.downcast_ref::<sim::SafetyStopped>();
            let printed =
                e.downcast_ref::<JsonReported>().is_some() || stopped.is_some_and(|s| s.1);
            // a script that asked for JSON gets JSON on failure too: one object, `error`
            // (unless the command printed its own, with its figures)
            if json && !printed {
                println!("{}", serde_json::json!({ "error": why }));
            }
            match stopped {
                Some(_) => ExitCode::from(sim::SafetyStopped::EXIT_CODE),
                None => ExitCode::FAILURE,
            }
        }
    }
}

impl Cmd {
    /// Whether the command was asked for `--json`: its failure is then printed as one JSON
    /// object with `error` (a sentence) on stdout, for every command in one place.
    fn json(&self) -> bool {
        match self {
            Cmd::Sim(a) => a.s.json,
            Cmd::Run(a) => a.s.json,
            Cmd::Kin(a) => a.json(),
            Cmd::Status(a) => a.json,
            Cmd::Swap(a) => a.json,
            Cmd::Stop(a) => a.json,
            Cmd::Reset(a) => a.json,
            Cmd::Param(a) => a.json(),
            Cmd::Bench(a) => a.json,
            Cmd::Report(a) => a.json,
            Cmd::Replay(a) => a.json,
            Cmd::Schema(a) => a.json(),
            Cmd::External(_) | Cmd::Plot(_) | Cmd::Monitor(_) | Cmd::RemoteProbe(_) => false,
        }
    }
}
