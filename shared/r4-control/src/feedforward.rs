//! Dual-space feedforward controller, paper eq. 4:
//! Γ = Hᵀ f + K_ffj q̈_d,  f = K_p e + K_i ∫e dt + K_d ė + K_ffc ẍ_d,  e = H (q_d − q_m).

use crate::laws::LawParams;
use crate::{ControlInput, Controller, Gain, GainBounds, Tunable, measured_jacobians};
use r4_model::{KinError, Robot, Vector3, Vector4};
use serde::{Deserialize, Serialize};

/// The law's name in a controller file.
pub const NAME: &str = "feedforward";

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeedforwardParams {
    /// K_p, N/m.
    pub kp: f64,
    /// K_i, N/(m·s).
    pub ki: f64,
    /// K_d, N·s/m.
    pub kd: f64,
    /// K_ffc: the Cartesian feedforward gain (a mass), kg.
    pub k_ffc: f64,
    /// K_ffj: the joint feedforward gain (an inertia), kg·m².
    pub k_ffj: f64,
    /// Anti-windup: |∫e dt| per axis is kept below this, m·s.
    pub integral_limit_m_s: f64,
    /// On activation, set the integrator so that the first torque equals the outgoing one
    /// (up to internal forces, which f cannot express).
    pub match_integrator_on_activate: bool,
    /// Bounds of live changes (`[tunable]`, `key = [min, max]`); absent keys take
    /// [`FeedforwardParams::GAINS`]' defaults.
    #[serde(default)]
    pub tunable: GainBounds,
}

impl FeedforwardParams {
    /// The live-tunable gains and their default bounds (five times the paper's gains, or so:
    /// room to tune, not to destabilise by a typing error), each valid up to a hundred times
    /// its default maximum (studies of far stronger gains, not overflows).
    pub const GAINS: &'static [Gain] = &[
        Gain::new("kp", "N/m", 0.0, 40_000.0).up_to(4e6),
        Gain::new("ki", "N/(m·s)", 0.0, 3_000.0).up_to(3e5),
        Gain::new("kd", "N·s/m", 0.0, 200.0).up_to(2e4),
        Gain::new("k_ffc", "kg", 0.0, 2.0).up_to(200.0),
        Gain::new("k_ffj", "kg·m²", 0.0, 0.06).up_to(6.0),
        Gain::new("integral_limit_m_s", "m·s", 1e-4, 0.1).up_to(10.0),
    ];
}

impl Tunable for FeedforwardParams {
    fn gains(&self) -> &'static [Gain] {
        Self::GAINS
    }

    fn bounds(&self) -> GainBounds {
        self.tunable
    }

    fn gain(&self, i: usize) -> f64 {
        match i {
            0 => self.kp,
            1 => self.ki,
            2 => self.kd,
            3 => self.k_ffc,
            4 => self.k_ffj,
            5 => self.integral_limit_m_s,
            _ => f64::NAN,
        }
    }

    fn set_gain(&mut self, i: usize, v: f64) {
        match i {
            0 => self.kp = v,
            1 => self.ki = v,
            2 => self.kd = v,
            3 => self.k_ffc = v,
            4 => self.k_ffj = v,
            5 => self.integral_limit_m_s = v,
            _ => {}
        }
    }
}

/// Every value is a gain: the gains' valid ranges are the file's checks.
impl LawParams for FeedforwardParams {
    fn build(&self, robot: Robot, dt: f64) -> Option<Box<dyn Controller>> {
        Some(Box::new(Feedforward::new(robot, *self, dt)))
    }

    fn clone_box(&self) -> Box<dyn LawParams> {
        Box::new(*self)
    }
}

#[derive(Clone, Debug)]
pub struct Feedforward {
    robot: Robot,
    p: FeedforwardParams,
    dt: f64,
    integral: Vector3<f64>,
    /// Torque to match at the next update (set by `activate`).
    handover: Option<Vector4<f64>>,
}

impl Feedforward {
    pub fn new(robot: Robot, p: FeedforwardParams, dt: f64) -> Feedforward {
        Feedforward {
            robot,
            p,
            dt,
            integral: Vector3::zeros(),
            handover: None,
        }
    }

    pub fn integral(&self) -> Vector3<f64> {
        self.integral
    }
}

impl Controller for Feedforward {
    fn law(&self) -> &'static str {
        NAME
    }

    fn reset(&mut self) {
        self.integral = Vector3::zeros();
        self.handover = None;
    }

    fn update(&mut self, input: &ControlInput<'_>) -> Result<Vector4<f64>, KinError> {
        let (s, r) = (input.state, input.reference);
        let (jm, h) = measured_jacobians(&self.robot, s)?;
        // paper eq. 3: small Cartesian errors from joint errors, Δx ≈ H Δq.
        let e = h * (Vector4::from(r.q_d) - Vector4::from(s.q));
        let e_dot = h * (Vector4::from(r.q_dot_d) - Vector4::from(s.q_dot));
        let lim = self.p.integral_limit_m_s;
        self.integral = (self.integral + e * self.dt).map(|v| v.clamp(-lim, lim));
        let x_ddot_d = Vector3::from(r.x_ddot_d);
        let q_ddot_d = Vector4::from(r.q_ddot_d);
        if let Some(gamma_out) = self.handover.take()
            && self.p.ki != 0.0
        {
            // Seen from the plate, J_mᵀ Γ = f + K_ffj J_mᵀ q̈_d (J_mᵀ Hᵀ = I): solve for ∫e.
            let f_target = jm.transpose() * (gamma_out - q_ddot_d * self.p.k_ffj);
            let rest = e * self.p.kp + e_dot * self.p.kd + x_ddot_d * self.p.k_ffc;
            self.integral = ((f_target - rest) / self.p.ki).map(|v| v.clamp(-lim, lim));
        }
        // paper eq. 4
        let f =
            e * self.p.kp + self.integral * self.p.ki + e_dot * self.p.kd + x_ddot_d * self.p.k_ffc;
        Ok(h.transpose() * f + q_ddot_d * self.p.k_ffj)
    }

    fn activate(&mut self, _input: &ControlInput<'_>, outgoing: &Vector4<f64>) {
        if self.p.match_integrator_on_activate {
            self.handover = Some(*outgoing);
        }
    }

    fn tunable(&self) -> Option<&dyn Tunable> {
        Some(&self.p)
    }

    fn tunable_mut(&mut self) -> Option<&mut dyn Tunable> {
        Some(&mut self.p)
    }
}
