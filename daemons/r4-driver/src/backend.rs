//! The robots the driver moves, chosen at start by robot.toml's `[driver] backend` or
//! `--backend`. A backend is its crate (r4-plant's `SimPlant`, r4-ethercat's `Drives`), its
//! table of robot.toml (`[plant]`, `[ethercat]`) and its arm in [`open`]; its flags are here.

use std::time::Duration;

use anyhow::Context;
use r4_config::{Backend, RobotConfig, Scenario};
use r4_plant::SimPlant;
use tracing::info;

use crate::{Mode, Robot};

/// The command line's choice of robot, over robot.toml's.
#[derive(Clone, Debug, clap::Args)]
pub struct BackendArgs {
    /// The robot to move, instead of robot.toml's `[driver] backend`: sim or ethercat.
    #[arg(long)]
    backend: Option<Backend>,
    /// The EtherCAT network interface, instead of robot.toml's `[ethercat] interface`.
    #[arg(long)]
    ethercat_interface: Option<String>,
    /// Reset drives found in fault at start (an operator's decision, after checking them).
    #[arg(long)]
    reset_drive_faults: bool,
}

/// The robot, opened: the simulator of the scenario's plant, or the drives brought up and
/// enabled.
pub fn open(
    a: &BackendArgs,
    mode: Mode,
    robot: &RobotConfig,
    scenario: &Scenario,
) -> anyhow::Result<Robot> {
    match a.backend.unwrap_or(robot.driver.backend) {
        Backend::Sim => Ok(Box::new(SimPlant::new(scenario.plant_params(robot))?)),
        Backend::Ethercat => open_ethercat(a, mode, robot),
    }
}

/// A process-data frame not back within this is lost (chosen: lockstep must not depend on
/// timing, so it waits long; real time cannot wait past a few ticks).
const LOCKSTEP_PDU_TIMEOUT: Duration = Duration::from_millis(100);
const REALTIME_PDU_TIMEOUT: Duration = Duration::from_millis(1);

/// The four drives of robot.toml's `[ethercat]` table, in OP and enabled.
fn open_ethercat(a: &BackendArgs, mode: Mode, robot: &RobotConfig) -> anyhow::Result<Robot> {
    let e = robot
        .ethercat
        .context("backend ethercat: robot.toml has no [ethercat] table (interface and drives)")?;
    let interface = match &a.ethercat_interface {
        Some(i) => r4_config::IfName::new(i)?.to_string(),
        None => e.interface.to_string(),
    };
    let opts = r4_ethercat::Options {
        interface: interface.clone(),
        joints: e.joints(),
        state_timeout: Duration::from_millis(e.state_timeout_ms),
        // Lockstep waits for its controller as long as it must: no watchdog there.
        watchdog: (mode == Mode::Realtime && e.watchdog_ms > 0)
            .then(|| Duration::from_millis(e.watchdog_ms)),
        cycle_timeout: match mode {
            Mode::Lockstep => LOCKSTEP_PDU_TIMEOUT,
            Mode::Realtime => REALTIME_PDU_TIMEOUT,
        },
        reset_faults: a.reset_drive_faults,
        estop: e.estop_input,
    };
    let drives = r4_ethercat::Drives::open(opts)?;
    // the interface in use: --ethercat-interface's when given
    info!(
        interface = %interface,
        "EtherCAT: 4 drives in OP, enabled in cyclic synchronous torque mode"
    );
    Ok(Box::new(drives))
}
