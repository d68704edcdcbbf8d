//! Control laws behind one small [`Controller`] trait.
//!
//! The lifecycle follows ros2_control: a controller is configured when it is built (from its
//! parameters), then [`Controller::update`] runs every tick, whether the controller is active
//! (its torque is applied) or in standby (computed, not applied — so integrators and estimates
//! stay warm for a swap). [`Controller::activate`] is called once at the tick where its output
//! starts being applied, with the torque that was applied just before, so a law can take over
//! bumplessly; [`Controller::deactivate`] when it drops back to standby.
//!
//! Laws: [`Feedforward`] (paper eq. 4), [`Adaptive`] (paper eqs. 6–9, sign and projection
//! corrected, optionally extended by joint friction terms), and [`Hold`] (the driver's damped
//! position hold). [`laws::registry`] lists the laws a controller file may name, each with its
//! parameters, checks and construction. Pure: no clock, no I/O, no allocation in `update`.

mod adaptive;
mod feedforward;
mod gains;
mod hold;
pub mod laws;

pub use adaptive::{
    Adaptive, AdaptiveFrictionParams, AdaptiveParams, FrictionAdaptation, ParamBounds,
};
pub use feedforward::{Feedforward, FeedforwardParams};
pub use gains::{
    Gain, GainBounds, GainBoundsError, GainRangeError, MAX_GAINS, MAX_KEY_LEN, NoGains, Tunable,
    index_of,
};
pub use hold::{Hold, HoldParams};

use r4_bus::{Reference, State};
use r4_model::{KinError, Matrix3x4, Matrix4x3, Robot, Vector3, Vector4};

/// What a controller sees at tick k.
#[derive(Clone, Copy, Debug)]
pub struct ControlInput<'a> {
    pub state: &'a State,
    pub reference: &'a Reference,
}

/// A control law. `update` must not allocate, block or log: it runs on the 10 kHz path.
pub trait Controller: Send {
    /// The law's name as written in a controller configuration (`law = "..."`).
    fn law(&self) -> &'static str;
    /// Back to the configured initial state (integrators zero, θ̂ = θ̂(0)).
    fn reset(&mut self);
    /// The torque for [t_k, t_k+1), N·m. Called every tick, active or standby.
    fn update(&mut self, input: &ControlInput<'_>) -> Result<Vector4<f64>, KinError>;
    /// Called once before `update` at the first tick whose output is applied. `outgoing` is the
    /// torque applied over the previous interval (another controller's or the hold's).
    fn activate(&mut self, _input: &ControlInput<'_>, _outgoing: &Vector4<f64>) {}
    /// Called when the controller's output stops being applied; it keeps computing in standby.
    fn deactivate(&mut self) {}
    /// The law's on-line estimates θ̂ (empty for laws without adaptation).
    fn estimates(&self) -> &[f64] {
        &[]
    }
    /// Names of the estimates, in order (e.g. `m_tot_kg`).
    fn estimate_names(&self) -> &'static [&'static str] {
        &[]
    }
    /// The law's parameters an operator may change while it runs (none by default).
    fn tunable(&self) -> Option<&dyn Tunable> {
        None
    }
    fn tunable_mut(&mut self) -> Option<&mut dyn Tunable> {
        None
    }
    /// The gains an operator may change while the law runs, with their default bounds.
    fn gains(&self) -> &'static [Gain] {
        self.tunable().map_or(&[], |t| t.gains())
    }
    /// Bounds of live changes given by the controller file (the rest take the defaults).
    fn gain_bounds(&self) -> GainBounds {
        self.tunable()
            .map_or_else(GainBounds::default, |t| t.bounds())
    }
    /// The current value of gain `i` of [`Controller::gains`].
    fn gain(&self, i: usize) -> f64 {
        self.tunable().map_or(f64::NAN, |t| t.gain(i))
    }
    /// Sets gain `i`; the caller has checked the bounds. Takes effect at the next `update`.
    fn set_gain(&mut self, i: usize, value: f64) {
        if let Some(t) = self.tunable_mut() {
            t.set_gain(i, value);
        }
    }
}

/// J_m and H at the measured pose of a state.
#[inline]
pub fn measured_jacobians(
    robot: &Robot,
    state: &State,
) -> Result<(Matrix4x3<f64>, Matrix3x4<f64>), KinError> {
    let jm = robot.jm(&Vector4::from(state.q), &Vector3::from(state.x))?;
    Ok((jm, Robot::h(&jm)))
}

/// Saturates each motor torque to ±limit.
#[inline]
pub fn saturate(t: &Vector4<f64>, limit: f64) -> Vector4<f64> {
    t.map(|v| v.clamp(-limit, limit))
}
