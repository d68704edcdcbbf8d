//! What every r4 daemon shares: the common arguments (`--namespace`, `--scenario`,
//! `--config-dir`), configuration loading with errors that name the file, logging through
//! `tracing` (RUST_LOG; to journald under systemd), the SIGTERM/SIGINT stop flag, and
//! systemd's notifications ([`notify`]).
//!
//! Logging is for setup, state changes and shutdown only: never on the per-tick path.

pub mod events;
pub mod notify;
/// The one parser of seconds-valued flags (`value_parser = r4_daemon::cli::seconds`).
pub use r4_rt::cli;
/// The one-line failure report ([`run`] prints it); for a daemon that reports two errors.
pub use r4_rt::report;

// The unit tests count allocations (events.rs): every count would be 0 without it.
#[cfg(test)]
#[global_allocator]
static ALLOC: r4_rt::alloc_counter::CountingAlloc = r4_rt::alloc_counter::CountingAlloc::new();

use std::path::PathBuf;

use clap::Args;
use r4_config::{ConfigError, ConfigSource, DEFAULT_SCENARIO, RobotConfig, Scenario};

/// Arguments every daemon takes.
#[derive(Args, Clone, Debug)]
pub struct CommonArgs {
    /// Prefix of every service name, so two stacks on one machine never cross.
    #[arg(long, env = "R4_NAMESPACE", default_value = "r4")]
    pub namespace: String,
    /// Scenario name (from the config) or path to a scenario file.
    #[arg(long, default_value = DEFAULT_SCENARIO)]
    pub scenario: String,
    /// A folder laid out like the repository's config/; without it the built-in defaults.
    #[arg(long, env = "R4_CONFIG_DIR")]
    pub config_dir: Option<PathBuf>,
}

impl CommonArgs {
    /// The configuration folder (which must exist and hold robot.toml), or the built-in one.
    pub fn source(&self) -> Result<ConfigSource, ConfigError> {
        ConfigSource::open(self.config_dir.clone())
    }

    /// The robot and the scenario, validated; logs where each file came from.
    pub fn load(&self) -> Result<(RobotConfig, Scenario), ConfigError> {
        let src = self.source()?;
        let robot = src.robot()?;
        tracing::info!("config: robot from {}", src.origin("robot", ""));
        let scenario = src.scenario(&self.scenario, &robot)?;
        tracing::info!(
            "config: scenario `{}` from {}",
            scenario.name,
            src.origin("scenarios", &self.scenario)
        );
        Ok((robot, scenario))
    }
}

/// Starts logging: to journald when systemd connected stderr to the journal (`JOURNAL_STREAM`
/// is set), with levels and fields kept as structured data; as text on stderr otherwise.
/// RUST_LOG filters, default `info`.
pub fn init_logging() {
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    if stderr_is_journal()
        && let Ok(journal) = tracing_journald::layer()
    {
        let _ = tracing_subscriber::registry()
            .with(filter)
            .with(journal)
            .try_init();
        return;
    }
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}

/// True when stderr is the journal stream systemd gave this service. `JOURNAL_STREAM` is
/// inherited by children whose stderr may be redirected elsewhere, so it must name stderr's
/// own device and inode ("DEV:INODE"), as systemd.exec(5) recommends.
fn stderr_is_journal() -> bool {
    use std::os::unix::fs::MetadataExt;
    let Some(stream) = std::env::var_os("JOURNAL_STREAM") else {
        return false;
    };
    let Ok(meta) = std::fs::metadata("/proc/self/fd/2") else {
        return false;
    };
    stream.to_str() == Some(format!("{}:{}", meta.dev(), meta.ino()).as_str())
}

/// Installs the SIGTERM/SIGINT handler; the loop polls [`stop_requested`].
pub fn install_signals() -> Result<(), r4_rt::signals::SignalError> {
    r4_rt::signals::install()
}

#[inline]
pub fn stop_requested() -> bool {
    r4_rt::signals::stop_requested()
}

/// Runs a daemon's `main`, printing its error as one sentence and exiting non-zero: the error
/// and its causes ([`r4_rt::report::sentence`]); `E` is the daemon's `anyhow::Error`.
pub fn run<E: AsRef<dyn std::error::Error + Send + Sync>>(
    name: &str,
    main: impl FnOnce() -> Result<(), E>,
) -> std::process::ExitCode {
    init_logging();
    if let Err(e) = install_signals() {
        eprintln!("{name}: {e}");
        return std::process::ExitCode::FAILURE;
    }
    match main() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            let e = r4_rt::report::sentence(e.as_ref());
            // Once: to the journal under systemd, as a plain sentence on a terminal.
            if stderr_is_journal() {
                tracing::error!("{e}");
            } else {
                eprintln!("{name}: {e}");
            }
            std::process::ExitCode::FAILURE
        }
    }
}

/// A run id that differs between runs (driver epochs, plan epochs): nanoseconds of wall time.
pub fn epoch_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(1)
}

/// A blocking wait's result, where an error caused by the stop signal (EINTR) is a plain
/// wake-up: `Ok(None)`, and the caller's loop sees the stop flag.
pub fn unless_stopping<T, E>(r: Result<Option<T>, E>) -> Result<Option<T>, E> {
    match r {
        Ok(v) => Ok(v),
        Err(_) if stop_requested() => Ok(None),
        Err(e) => Err(e),
    }
}

/// Like [`unless_stopping`] for any wait: an error while stopping becomes `on_stop`.
pub fn tolerate_stop<T, E>(r: Result<T, E>, on_stop: T) -> Result<T, E> {
    match r {
        Ok(v) => Ok(v),
        Err(_) if stop_requested() => Ok(on_stop),
        Err(e) => Err(e),
    }
}

/// Gives the calling thread (a control loop's) a pool of small blocks, so that iceoryx2's
/// per-loan allocation never reaches the system allocator on the 10 kHz path (see
/// `r4_rt::alloc_counter::use_pool_on_this_thread`). Call it once, before the loop.
pub fn use_block_pool() {
    // 1024 blocks of 64 bytes: a loop holds a handful at a time (one per sample in flight).
    if let Err(e) = r4_rt::alloc_counter::use_pool_on_this_thread(1024) {
        tracing::warn!(
            "no block pool for this loop: {e}; small allocations go to the system allocator"
        );
    }
}

/// Logs a control loop's heap use after its warm-up (see [`r4_rt::alloc_counter::AllocationAudit`]):
/// the line system tests read to prove the loop never calls the system allocator.
pub fn report_allocations(what: &str, audit: &r4_rt::alloc_counter::AllocationAudit) {
    match audit.summary() {
        Some(s) => tracing::info!(
            iterations = s.iterations,
            allocations = s.allocations,
            pool_blocks = s.pool_blocks,
            iceoryx2_loans = s.loans,
            "{what} after warm-up: {} system allocations in {} iterations, {} pool blocks, {} iceoryx2 loans (each takes one small block inside iceoryx2 0.10)",
            s.allocations,
            s.iterations,
            s.pool_blocks,
            s.loans
        ),
        None => tracing::info!(
            "{what}: too short to audit its heap use, or the counting allocator is not installed"
        ),
    }
    for (i, t) in audit.traces().iter().enumerate() {
        tracing::info!("{what}: system allocation {} after warm-up at\n{t}", i + 1);
    }
}
