//! The robot as the driver sees it: [`Hardware`] reads the encoders and writes motor torques,
//! like a ros2_control hardware interface. [`SimPlant`] is the simulated R4 that implements it
//! with the true masses and the effects the controllers do not model (docs/model.md, "Dynamics").
//!
//! Pure: no clock, no threads, no I/O. The simulator advances by exactly Δt per `write`.

use r4_bus::{Truth, gripper};
use r4_model::{KinError, MassModel, Pose, Robot, Vector3, Vector4, direct_dynamics};
use serde::{Deserialize, Serialize};

/// The read/write interface of a robot (simulated or a real drive).
pub trait Hardware: Send {
    /// Samples the encoders at t_k: measured joint positions, rad.
    fn read(&mut self) -> Vector4<f64>;
    /// Applies `torque` (already checked and saturated by the driver) over [t_k, t_k+1).
    /// A simulator integrates the interval here; a real drive only writes the set-points.
    fn write(&mut self, torque: &Vector4<f64>) -> Result<(), PlantError>;
    /// The safety supervisor's category 0 stop (and a category 1's end): no torque over
    /// [t_k, t_k+1). A simulator integrates the interval with zero torque; a drive does its
    /// own reaction (CiA 402 quick stop or disable voltage) instead of taking a set-point.
    fn torque_off(&mut self) -> Result<(), PlantError> {
        self.write(&Vector4::zeros())
    }
    /// The emergency-stop input (a drive's digital input), sampled with the encoders: pressed
    /// or not. None wired: never pressed.
    fn estop_pressed(&self) -> bool {
        false
    }
    /// What a simulator knows and a sensor does not (None for a real drive).
    fn truth(&self) -> Option<Truth> {
        None
    }
    /// A gripper event from the reference (PICK attaches the payload, PLACE releases it).
    fn gripper(&mut self, _event: u64) {}
    /// Sets the carried payload directly (operator command or scenario event), kg.
    fn set_payload(&mut self, _kg: f64) -> Result<(), PlantError> {
        Err(PlantError::Unsupported(
            "this robot cannot change its payload on command",
        ))
    }
    /// A fieldbus backend's counters (None for a simulator).
    fn bus(&self) -> Option<BusCounters> {
        None
    }
    /// Called once, right before the first tick: a fieldbus backend arms what must not run
    /// while the driver is still setting up (the drives' watchdog).
    fn start(&mut self) -> Result<(), PlantError> {
        Ok(())
    }
    /// Brings the robot to a safe, powerless state before the driver exits (drives to switch
    /// on disabled, then the bus out of OP). Nothing to do for a simulator.
    fn shutdown(&mut self) -> Result<(), PlantError> {
        Ok(())
    }
}

impl<H: Hardware + ?Sized> Hardware for Box<H> {
    fn read(&mut self) -> Vector4<f64> {
        (**self).read()
    }
    fn write(&mut self, torque: &Vector4<f64>) -> Result<(), PlantError> {
        (**self).write(torque)
    }
    fn torque_off(&mut self) -> Result<(), PlantError> {
        (**self).torque_off()
    }
    fn estop_pressed(&self) -> bool {
        (**self).estop_pressed()
    }
    fn truth(&self) -> Option<Truth> {
        (**self).truth()
    }
    fn gripper(&mut self, event: u64) {
        (**self).gripper(event)
    }
    fn set_payload(&mut self, kg: f64) -> Result<(), PlantError> {
        (**self).set_payload(kg)
    }
    fn bus(&self) -> Option<BusCounters> {
        (**self).bus()
    }
    fn start(&mut self) -> Result<(), PlantError> {
        (**self).start()
    }
    fn shutdown(&mut self) -> Result<(), PlantError> {
        (**self).shutdown()
    }
}

/// What a fieldbus backend counts since it started.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BusCounters {
    /// Slaves (drives) found on the bus.
    pub slaves: u64,
    /// Process-data exchanges made in ticks.
    pub cycles: u64,
    /// Exchanges whose working counter was short (or whose frame did not come back).
    pub wkc_errors: u64,
    /// Faults reported to the driver.
    pub faults: u64,
}

/// What went wrong on the bus, and where: the driver's fault, shown by `r4 status`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BusFault {
    /// Position of the slave on the bus (0 = first after the master).
    pub slave: u16,
    pub kind: BusFaultKind,
    /// The kind's code: 0x603F for a drive fault, the AL status code, the statusword, or the
    /// working counter received.
    pub code: u32,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BusFaultKind {
    /// The working counter came back short: this slave and the ones after it did not process
    /// the frame (link down); `code` is the counter received.
    WorkingCounter = r4_bus::fault_kind::WORKING_COUNTER as isize,
    /// Frames did not come back at all, several ticks in a row; `code` is how many.
    LostFrames = r4_bus::fault_kind::LOST_FRAMES as isize,
    /// The drive reports a fault; `code` is its error code 0x603F.
    DriveFault = r4_bus::fault_kind::DRIVE_FAULT as isize,
    /// The drive left Operation Enabled by itself; `code` is its statusword.
    DriveDisabled = r4_bus::fault_kind::DRIVE_DISABLED as isize,
    /// The slave left OP; `code` is its AL state.
    AlState = r4_bus::fault_kind::AL_STATE as isize,
}

impl BusFaultKind {
    pub fn from_code(c: u64) -> Option<BusFaultKind> {
        use BusFaultKind::*;
        [
            WorkingCounter,
            LostFrames,
            DriveFault,
            DriveDisabled,
            AlState,
        ]
        .into_iter()
        .find(|k| *k as u64 == c)
    }
}

impl std::fmt::Display for BusFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&r4_bus::fault_kind::describe(
            self.kind as u64,
            self.slave as u64,
            self.code as u64,
        ))
    }
}

#[derive(Clone, Debug)]
pub enum PlantError {
    /// The simulated plate left the reachable workspace; the simulation stopped it there.
    LeftWorkspace(KinError),
    Unsupported(&'static str),
    BadValue(String),
    /// A backend's own failure outside the tick (arming, shutdown): the backend's typed error,
    /// which lives in its crate (this pure one does not know it; callers can downcast). Shown
    /// transparently: its sentence, and its source as this error's source. An `Arc` so that the
    /// driver can keep a copy of its fault.
    Backend(std::sync::Arc<dyn std::error::Error + Send + Sync>),
    /// A fieldbus backend lost its drives, or a drive faulted.
    Bus(BusFault),
}

impl std::fmt::Display for PlantError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PlantError::LeftWorkspace(e) => {
                write!(f, "the simulated robot left its workspace: {e}")
            }
            PlantError::Unsupported(s) => f.write_str(s),
            PlantError::BadValue(s) => f.write_str(s),
            PlantError::Backend(e) => e.fmt(f),
            PlantError::Bus(b) => write!(f, "EtherCAT: {b}"),
        }
    }
}

impl std::error::Error for PlantError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            // transparent: the backend's error is this one's sentence, so its source is ours
            PlantError::Backend(e) => e.source(),
            _ => None,
        }
    }
}

impl PlantError {
    /// A backend's own typed failure (see [`PlantError::Backend`]).
    pub fn backend(e: impl std::error::Error + Send + Sync + 'static) -> PlantError {
        PlantError::Backend(std::sync::Arc::new(e))
    }
}

impl PlantError {
    /// The fault as DriverStatus carries it: ([`r4_bus::fault_kind`] code, slave, code).
    pub fn status_codes(&self) -> (u64, u64, u64) {
        match self {
            PlantError::Bus(b) => (b.kind as u64, b.slave as u64, b.code as u64),
            PlantError::LeftWorkspace(_) => (r4_bus::fault_kind::LEFT_WORKSPACE, 0, 0),
            _ => (r4_bus::fault_kind::OTHER, 0, 0),
        }
    }
}

/// Smoothed Coulomb plus viscous joint friction, per joint: F = F_c·tanh(q̇/ε) + F_v·q̇.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Friction {
    pub enabled: bool,
    /// F_c per joint, N·m.
    pub coulomb_nm: [f64; 4],
    /// ε of the tanh smoothing, rad/s.
    pub coulomb_smoothing_rad_s: f64,
    /// F_v per joint, N·m·s/rad.
    pub viscous_nm_s_rad: [f64; 4],
}

impl Friction {
    #[inline]
    pub fn torque(&self, q_dot: &Vector4<f64>) -> Vector4<f64> {
        if !self.enabled {
            return Vector4::zeros();
        }
        Vector4::from_fn(|i, _| {
            self.coulomb_nm[i] * (q_dot[i] / self.coulomb_smoothing_rad_s).tanh()
                + self.viscous_nm_s_rad[i] * q_dot[i]
        })
    }
}

/// Everything that defines the simulated robot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantParams {
    pub geometry: r4_model::Geometry,
    /// True masses without payload.
    pub mass: MassModel,
    /// Payload carried at start, kg.
    pub payload_kg: f64,
    /// Payload that a PICK event attaches, kg.
    pub gripper_payload_kg: f64,
    pub friction: Friction,
    /// Actuator saturation, N·m per motor (the physical limit, also enforced by the driver).
    pub torque_limit_nm: f64,
    /// Encoder counts per revolution; 0 means an ideal encoder.
    pub encoder_counts_per_rev: u64,
    /// Gravity on the plate (M_tot) and on the elbow half of each forearm.
    pub gravity: bool,
    pub gravity_mps2: f64,
    /// Mass lumped at each elbow (half a forearm), used only for gravity, kg.
    pub elbow_mass_kg: f64,
    /// Control period Δt, s.
    pub dt: f64,
    /// Plate position at rest at t = 0, m.
    pub initial_position: [f64; 3],
}

/// The simulated R4: direct dynamics (corrected eq. 1) with true masses, RK4 with the torque
/// held over each Δt.
#[derive(Clone, Debug)]
pub struct SimPlant {
    robot: Robot,
    p: PlantParams,
    payload: f64,
    x: Vector3<f64>,
    x_dot: Vector3<f64>,
    q: Vector4<f64>,
    /// The legs' geometry at `x`, kept from the end of the last step for the first stage of the
    /// next (None until the first step).
    pose: Option<Pose>,
    tick: u64,
    /// Encoder resolution, rad per count (0: ideal).
    quantum: f64,
}

impl SimPlant {
    pub fn new(p: PlantParams) -> Result<SimPlant, PlantError> {
        let robot = Robot::new(p.geometry);
        let x = Vector3::from(p.initial_position);
        let q = robot.ik(&x).map_err(PlantError::LeftWorkspace)?;
        let quantum = if p.encoder_counts_per_rev == 0 {
            0.0
        } else {
            std::f64::consts::TAU / p.encoder_counts_per_rev as f64
        };
        Ok(SimPlant {
            robot,
            payload: p.payload_kg,
            p,
            x,
            x_dot: Vector3::zeros(),
            q,
            pose: None,
            tick: 0,
            quantum,
        })
    }

    pub fn params(&self) -> &PlantParams {
        &self.p
    }

    /// True masses now (payload included).
    pub fn true_mass(&self) -> MassModel {
        MassModel {
            m_tot: self.p.mass.m_tot + self.payload,
            i_tot: self.p.mass.i_tot,
        }
    }

    pub fn position(&self) -> Vector3<f64> {
        self.x
    }

    pub fn velocity(&self) -> Vector3<f64> {
        self.x_dot
    }

    /// Plate acceleration for state (x, ẋ) under motor torque Γ.
    fn accel(
        &self,
        x: &Vector3<f64>,
        v: &Vector3<f64>,
        gamma: &Vector4<f64>,
    ) -> Result<Vector3<f64>, KinError> {
        self.accel_at(&self.robot.pose(x)?, v, gamma)
    }

    /// [`SimPlant::accel`] at a pose already computed.
    #[inline]
    fn accel_at(
        &self,
        pose: &Pose,
        v: &Vector3<f64>,
        gamma: &Vector4<f64>,
    ) -> Result<Vector3<f64>, KinError> {
        let jm = pose.jm();
        let jm_dot = pose.jm_dot(v);
        let mass = self.true_mass();
        let q_dot = jm * v;
        let mut g_eff = gamma - self.p.friction.torque(&q_dot);
        let mut f_ext = Vector3::zeros();
        if self.p.gravity {
            f_ext.z = -mass.m_tot * self.p.gravity_mps2;
            // Elbow mass at height −l·sin q: gravity's torque is m_e·g·l·cos q (drives q down).
            let q = pose.q();
            for i in 0..4 {
                g_eff[i] +=
                    self.p.elbow_mass_kg * self.p.gravity_mps2 * self.p.geometry.l * q[i].cos();
            }
        }
        Ok(direct_dynamics(&mass, &jm, &jm_dot, v, &g_eff, &f_ext))
    }

    fn rk4(&self, gamma: &Vector4<f64>) -> Result<(Vector3<f64>, Vector3<f64>), KinError> {
        let h = self.p.dt;
        let (x0, v0) = (self.x, self.x_dot);
        let a1 = match &self.pose {
            Some(pose) => self.accel_at(pose, &v0, gamma)?,
            None => self.accel(&x0, &v0, gamma)?,
        };
        let (x2, v2) = (x0 + v0 * (h / 2.0), v0 + a1 * (h / 2.0));
        let a2 = self.accel(&x2, &v2, gamma)?;
        let (x3, v3) = (x0 + v2 * (h / 2.0), v0 + a2 * (h / 2.0));
        let a3 = self.accel(&x3, &v3, gamma)?;
        let (x4, v4) = (x0 + v3 * h, v0 + a3 * h);
        let a4 = self.accel(&x4, &v4, gamma)?;
        let x = x0 + (v0 + v2 * 2.0 + v3 * 2.0 + v4) * (h / 6.0);
        let v = v0 + (a1 + a2 * 2.0 + a3 * 2.0 + a4) * (h / 6.0);
        Ok((x, v))
    }
}

impl Hardware for SimPlant {
    fn read(&mut self) -> Vector4<f64> {
        if self.quantum == 0.0 {
            return self.q;
        }
        self.q.map(|q| (q / self.quantum).round() * self.quantum)
    }

    fn write(&mut self, torque: &Vector4<f64>) -> Result<(), PlantError> {
        let lim = self.p.torque_limit_nm;
        let gamma = torque.map(|t| t.clamp(-lim, lim));
        match self
            .rk4(&gamma)
            .and_then(|(x, v)| Ok((x, v, self.robot.pose(&x)?)))
        {
            Ok((x, v, pose)) => {
                self.x = x;
                self.x_dot = v;
                self.q = pose.q();
                self.pose = Some(pose);
                self.tick += 1;
                Ok(())
            }
            Err(e) => {
                // A real robot would hit its mechanical limits: stop the plate where it was.
                self.x_dot = Vector3::zeros();
                self.tick += 1;
                Err(PlantError::LeftWorkspace(e))
            }
        }
    }

    fn truth(&self) -> Option<Truth> {
        let mass = self.true_mass();
        Some(Truth {
            tick: self.tick,
            t: self.tick as f64 * self.p.dt,
            x: self.x.into(),
            x_dot: self.x_dot.into(),
            q: self.q.into(),
            m_tot: mass.m_tot,
            i_tot: mass.i_tot,
            payload: self.payload,
        })
    }

    fn gripper(&mut self, event: u64) {
        match event {
            gripper::PICK => self.payload = self.p.gripper_payload_kg,
            gripper::PLACE => self.payload = 0.0,
            _ => {}
        }
    }

    fn set_payload(&mut self, kg: f64) -> Result<(), PlantError> {
        if !(kg.is_finite() && (0.0..=10.0).contains(&kg)) {
            return Err(PlantError::BadValue(format!(
                "payload {kg} kg is outside 0..=10 kg"
            )));
        }
        self.payload = kg;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn ideal() -> PlantParams {
        PlantParams {
            geometry: r4_model::Geometry::PAPER,
            mass: MassModel {
                m_tot: 0.625,
                i_tot: 0.012,
            },
            payload_kg: 0.0,
            gripper_payload_kg: 0.2,
            friction: Friction {
                enabled: false,
                coulomb_nm: [1.0; 4],
                coulomb_smoothing_rad_s: 0.01,
                viscous_nm_s_rad: [0.05; 4],
            },
            torque_limit_nm: 127.0,
            encoder_counts_per_rev: 0,
            gravity: false,
            gravity_mps2: 9.81,
            elbow_mass_kg: 0.0,
            dt: 1e-4,
            initial_position: [0.0, 0.0, -0.55],
        }
    }

    #[test]
    fn rests_without_torque() {
        let mut p = SimPlant::new(ideal()).unwrap();
        for _ in 0..1000 {
            p.write(&Vector4::zeros()).unwrap();
        }
        assert_eq!(p.position(), Vector3::new(0.0, 0.0, -0.55));
    }

    #[test]
    fn inverse_dynamics_torque_produces_the_commanded_acceleration() {
        // With the model's own masses and no unmodelled effects, eq. 2's torque held over one
        // step accelerates the plate as asked (up to the O(Δt) change of the pose in the step).
        let mut p = SimPlant::new(ideal()).unwrap();
        let r = Robot::paper();
        let x = p.position();
        let jp = r.joint_point(&x).unwrap();
        let a = Vector3::new(50.0, -20.0, 10.0);
        let gamma = r4_model::inverse_dynamics(
            &p.true_mass(),
            &jp.jm,
            &jp.h,
            &r4_model::Matrix4x3::zeros(),
            &Vector3::zeros(),
            &a,
        );
        p.write(&gamma).unwrap();
        let a_meas = p.velocity() / 1e-4;
        assert!((a_meas - a).amax() < 1e-2 * a.amax(), "{a_meas:?}");
    }

    #[test]
    fn encoder_quantises_to_its_resolution() {
        let mut params = ideal();
        params.encoder_counts_per_rev = 1 << 20;
        params.initial_position = [0.0123, -0.0456, -0.5432];
        let mut p = SimPlant::new(params).unwrap();
        let q = p.read();
        let quantum = std::f64::consts::TAU / (1u64 << 20) as f64;
        for i in 0..4 {
            let counts = q[i] / quantum;
            assert!((counts - counts.round()).abs() < 1e-6);
            assert!((q[i] - p.q[i]).abs() <= quantum / 2.0 + 1e-15);
        }
    }

    #[test]
    fn friction_opposes_motion() {
        let f = Friction {
            enabled: true,
            coulomb_nm: [1.0; 4],
            coulomb_smoothing_rad_s: 0.01,
            viscous_nm_s_rad: [0.05; 4],
        };
        let t = f.torque(&Vector4::new(1.0, -1.0, 0.0, 10.0));
        assert!(t[0] > 1.0 && t[1] < -1.0 && t[2] == 0.0 && (t[3] - 1.5).abs() < 1e-9);
    }

    #[test]
    fn torque_is_saturated_at_the_actuator() {
        let mut a = SimPlant::new(ideal()).unwrap();
        let mut b = SimPlant::new(ideal()).unwrap();
        a.write(&Vector4::new(500.0, 0.0, 0.0, 0.0)).unwrap();
        b.write(&Vector4::new(127.0, 0.0, 0.0, 0.0)).unwrap();
        assert_eq!(a.position(), b.position());
    }

    #[test]
    fn gripper_attaches_and_releases_the_payload() {
        let mut p = SimPlant::new(ideal()).unwrap();
        p.gripper(gripper::PICK);
        assert!((p.true_mass().m_tot - 0.825).abs() < 1e-12);
        p.gripper(gripper::PLACE);
        assert!((p.true_mass().m_tot - 0.625).abs() < 1e-12);
        assert!(p.set_payload(-1.0).is_err());
    }
}
