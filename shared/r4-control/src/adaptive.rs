//! Dual-space adaptive controller, paper eqs. 6–9 with the corrections of docs/model.md
//! ("The adaptive law", "Corrections to the paper"):
//!
//! Γ = Hᵀ (M̂_tot ẍ_d + K_p e_c + K_d ė_c) + Î_tot q̈_d,   e_c = x_d − x,  ė_c = ẋ_d − ẋ.
//!
//! Seen from the plate this is F = Y_r θ̂ + K_p e_c + K_d ė_c with Y_r = [ẍ_d, J_mᵀ q̈_d] and
//! θ̂ = [M̂_tot, Î_tot]. Adaptation φ = +Y_rᵀ s with s = ė_c + λ e_c, λ = λ₀/(1 + ‖e_c‖) — the
//! paper prints −, which drives both estimates to their lower bounds — and the smooth projection
//! of eq. 9 with its lost φ_i factors restored.
//!
//! With [`FrictionAdaptation`] the regressor is extended by per-joint viscous and smoothed
//! Coulomb friction (the paper's future work): the law adds Σ_i (F̂_v,i q̇_d,i +
//! F̂_c,i tanh(q̇_d,i/ε)) at motor i, whose plate-space regressor columns are
//! q̇_d,i J_m[i,:]ᵀ and tanh(q̇_d,i/ε) J_m[i,:]ᵀ, so φ for them is that column dotted with s.
//! Every parameter is projected the same way, so all stay in [a − δ, b + δ].

use crate::laws::{LawParams, ParamError, check, non_negative, positive};
use crate::{ControlInput, Controller, Gain, GainBounds, Tunable, measured_jacobians};
use r4_model::{KinError, Robot, Vector3, Vector4};
use serde::{Deserialize, Serialize};

/// The plain law's name in a controller file.
pub const NAME: &str = "adaptive";
/// The name of the law with the friction extension.
pub const NAME_FRICTION: &str = "adaptive-friction";

/// Gain, bounds and start value of one adapted parameter.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamBounds {
    /// Adaptation gain γ_ii.
    pub gamma: f64,
    /// Projection bounds [a_i, b_i].
    pub min: f64,
    pub max: f64,
    /// Width δ_i of the smooth projection band beyond each bound.
    pub delta: f64,
    /// θ̂_i(0).
    pub initial: f64,
}

impl ParamBounds {
    /// θ̂̇_i of eq. 9 (corrected): the plain gradient inside the bounds or moving inwards, scaled
    /// down to zero across the band of width δ when moving outwards.
    #[inline]
    pub fn rate(&self, theta: f64, phi: f64) -> f64 {
        let g = self.gamma * phi;
        if theta >= self.max && phi > 0.0 {
            g * (1.0 + (self.max - theta) / self.delta)
        } else if theta <= self.min && phi < 0.0 {
            g * (1.0 + (theta - self.min) / self.delta)
        } else {
            g
        }
    }

    /// One Euler step of the projected adaptation. In continuous time the band stops θ̂ at
    /// b + δ; a discrete step larger than δ could cross it, so the band's edge is enforced.
    #[inline]
    pub fn step(&self, theta: f64, phi: f64, dt: f64) -> f64 {
        (theta + self.rate(theta, phi) * dt).clamp(self.min - self.delta, self.max + self.delta)
    }
}

/// The friction extension of the regressor: one viscous and one Coulomb estimate per joint.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionAdaptation {
    /// ε of tanh(q̇_d/ε), rad/s.
    pub smoothing_rad_s: f64,
    /// F̂_v,i, N·m·s/rad.
    pub viscous: ParamBounds,
    /// F̂_c,i, N·m.
    pub coulomb: ParamBounds,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdaptiveParams {
    /// K_p, N/m.
    pub kp: f64,
    /// K_d, N·s/m.
    pub kd: f64,
    /// λ₀ of λ = λ₀/(1 + ‖e_c‖), 1/s.
    pub lambda0: f64,
    /// M̂_tot, kg.
    pub m_tot: ParamBounds,
    /// Î_tot, kg·m².
    pub i_tot: ParamBounds,
    /// Present for the `adaptive-friction` law.
    pub friction: Option<FrictionAdaptation>,
    /// Bounds of live changes (`[tunable]`, `key = [min, max]`); absent keys take
    /// [`Tunable::gains`]' defaults.
    #[serde(default)]
    pub tunable: GainBounds,
}

/// The adaptive law's live-tunable gains (defaults: about five times the shipped values; each
/// valid up to a hundred times its default maximum); the friction law adds its two adaptation
/// gains.
const GAINS_FRICTION: &[Gain] = &[
    Gain::new("kp", "N/m", 0.0, 40_000.0).up_to(4e6),
    Gain::new("kd", "N·s/m", 0.0, 200.0).up_to(2e4),
    Gain::new("lambda0", "1/s", 0.0, 250.0).up_to(2.5e4),
    Gain::new("m_tot.gamma", "kg·s²/m²", 0.0, 1.0).up_to(100.0),
    Gain::new("i_tot.gamma", "kg·m²·s²", 0.0, 7.5e-4).up_to(7.5e-2),
    Gain::new("friction.viscous.gamma", "N·m·s²/rad³", 0.0, 0.1).up_to(10.0),
    Gain::new("friction.coulomb.gamma", "N·m/rad", 0.0, 10.0).up_to(1000.0),
];

/// The live-tunable gains of the law, with or without the friction extension.
impl Tunable for AdaptiveParams {
    fn gains(&self) -> &'static [Gain] {
        if self.friction.is_some() {
            GAINS_FRICTION
        } else {
            &GAINS_FRICTION[..5]
        }
    }

    fn bounds(&self) -> GainBounds {
        self.tunable
    }

    fn gain(&self, i: usize) -> f64 {
        match (i, &self.friction) {
            (0, _) => self.kp,
            (1, _) => self.kd,
            (2, _) => self.lambda0,
            (3, _) => self.m_tot.gamma,
            (4, _) => self.i_tot.gamma,
            (5, Some(f)) => f.viscous.gamma,
            (6, Some(f)) => f.coulomb.gamma,
            _ => f64::NAN,
        }
    }

    fn set_gain(&mut self, i: usize, v: f64) {
        match (i, &mut self.friction) {
            (0, _) => self.kp = v,
            (1, _) => self.kd = v,
            (2, _) => self.lambda0 = v,
            (3, _) => self.m_tot.gamma = v,
            (4, _) => self.i_tot.gamma = v,
            (5, Some(f)) => f.viscous.gamma = v,
            (6, Some(f)) => f.coulomb.gamma = v,
            _ => {}
        }
    }
}

impl AdaptiveParams {
    /// The checks both laws make: non-empty projection bounds, estimates that stay physical,
    /// and the friction extension's values when it is there.
    fn validate_estimates(&self) -> Result<(), ParamError> {
        self.m_tot.validate("m_tot")?;
        check(
            "m_tot.min",
            self.m_tot.min,
            self.m_tot.min - self.m_tot.delta > 0.0,
            "min − delta must stay > 0 (a mass)",
        )?;
        self.i_tot.validate("i_tot")?;
        check(
            "i_tot.min",
            self.i_tot.min,
            self.i_tot.min - self.i_tot.delta > 0.0,
            "min − delta must stay > 0 (an inertia)",
        )?;
        if let Some(fr) = &self.friction {
            positive("friction.smoothing_rad_s", fr.smoothing_rad_s)?;
            fr.viscous.validate("friction.viscous")?;
            fr.coulomb.validate("friction.coulomb")?;
        }
        Ok(())
    }
}

impl ParamBounds {
    /// The bounds of the table `key`: a gain ≥ 0, a band > 0, `min` below `max`, and the start
    /// value within the band.
    // `!(a <= b)` is also true for NaN: it refuses both at once.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    fn validate(&self, key: &str) -> Result<(), ParamError> {
        non_negative(&format!("{key}.gamma"), self.gamma)?;
        positive(&format!("{key}.delta"), self.delta)?;
        if !(self.min < self.max) || !self.min.is_finite() || !self.max.is_finite() {
            return Err(ParamError::new(
                format!("{key}.min"),
                format!(
                    "bounds [{}, {}] are empty: `min` must be below `max`",
                    self.min, self.max
                ),
            ));
        }
        let (lo, hi) = (self.min - self.delta, self.max + self.delta);
        check(
            &format!("{key}.initial"),
            self.initial,
            (lo..=hi).contains(&self.initial),
            &format!("must be in [min − delta, max + delta] = [{lo}, {hi}]"),
        )
    }
}

/// `law = "adaptive"`: no `[friction]` table.
impl LawParams for AdaptiveParams {
    fn validate(&self) -> Result<(), ParamError> {
        self.validate_estimates()?;
        if self.friction.is_some() {
            return Err(ParamError::new(
                "friction",
                format!("law `{NAME}` takes no [friction] table (use law = \"{NAME_FRICTION}\")"),
            ));
        }
        Ok(())
    }

    fn build(&self, robot: Robot, dt: f64) -> Option<Box<dyn Controller>> {
        Some(Box::new(Adaptive::new(robot, *self, dt)))
    }

    fn clone_box(&self) -> Box<dyn LawParams> {
        Box::new(*self)
    }
}

/// `law = "adaptive-friction"`: the adaptive law's parameters with their `[friction]` table.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct AdaptiveFrictionParams(pub AdaptiveParams);

impl Tunable for AdaptiveFrictionParams {
    fn gains(&self) -> &'static [Gain] {
        self.0.gains()
    }
    fn bounds(&self) -> GainBounds {
        self.0.bounds()
    }
    fn gain(&self, i: usize) -> f64 {
        self.0.gain(i)
    }
    fn set_gain(&mut self, i: usize, v: f64) {
        self.0.set_gain(i, v)
    }
}

impl LawParams for AdaptiveFrictionParams {
    fn validate(&self) -> Result<(), ParamError> {
        if self.0.friction.is_none() {
            return Err(ParamError::new(
                "friction",
                format!("law `{NAME_FRICTION}` needs a [friction] table"),
            ));
        }
        self.0.validate_estimates()
    }

    fn build(&self, robot: Robot, dt: f64) -> Option<Box<dyn Controller>> {
        self.0.build(robot, dt)
    }

    fn clone_box(&self) -> Box<dyn LawParams> {
        Box::new(*self)
    }
}

/// Most estimates: M̂, Î, 4 viscous, 4 Coulomb.
const MAX_THETA: usize = 10;

#[derive(Clone, Debug)]
pub struct Adaptive {
    robot: Robot,
    p: AdaptiveParams,
    dt: f64,
    theta: [f64; MAX_THETA],
    n: usize,
}

const NAMES: [&str; MAX_THETA] = [
    "m_tot_kg",
    "i_tot_kgm2",
    "fv0_nms",
    "fv1_nms",
    "fv2_nms",
    "fv3_nms",
    "fc0_nm",
    "fc1_nm",
    "fc2_nm",
    "fc3_nm",
];

impl Adaptive {
    pub fn new(robot: Robot, p: AdaptiveParams, dt: f64) -> Adaptive {
        let n = if p.friction.is_some() { MAX_THETA } else { 2 };
        let mut a = Adaptive {
            robot,
            p,
            dt,
            theta: [0.0; MAX_THETA],
            n,
        };
        a.reset();
        a
    }

    fn bounds(&self, i: usize) -> ParamBounds {
        match (i, &self.p.friction) {
            (0, _) => self.p.m_tot,
            (1, _) => self.p.i_tot,
            (2..=5, Some(f)) => f.viscous,
            (_, Some(f)) => f.coulomb,
            (_, None) => self.p.i_tot,
        }
    }

    /// M̂_tot, kg.
    pub fn m_hat(&self) -> f64 {
        self.theta[0]
    }

    pub fn params(&self) -> &AdaptiveParams {
        &self.p
    }
}

impl Controller for Adaptive {
    fn law(&self) -> &'static str {
        if self.p.friction.is_some() {
            NAME_FRICTION
        } else {
            NAME
        }
    }

    fn reset(&mut self) {
        for i in 0..self.n {
            self.theta[i] = self.bounds(i).initial;
        }
    }

    #[allow(clippy::needless_range_loop)] // the parameters index several arrays, as eqs. 6-9 do
    fn update(&mut self, input: &ControlInput<'_>) -> Result<Vector4<f64>, KinError> {
        let (s, r) = (input.state, input.reference);
        let (jm, h) = measured_jacobians(&self.robot, s)?;
        let e_c = Vector3::from(r.x_d) - Vector3::from(s.x);
        let e_c_dot = Vector3::from(r.x_dot_d) - Vector3::from(s.x_dot);
        let x_ddot_d = Vector3::from(r.x_ddot_d);
        let q_ddot_d = Vector4::from(r.q_ddot_d);
        let q_dot_d = Vector4::from(r.q_dot_d);

        // paper eq. 6 (with θ̂ of this tick)
        let mut gamma = h.transpose()
            * (x_ddot_d * self.theta[0] + e_c * self.p.kp + e_c_dot * self.p.kd)
            + q_ddot_d * self.theta[1];

        // paper eq. 8, sign corrected: φ = +Y_rᵀ s.
        let lambda = self.p.lambda0 / (1.0 + e_c.norm());
        let sv = e_c_dot + e_c * lambda;
        let mut phi = [0.0; MAX_THETA];
        phi[0] = x_ddot_d.dot(&sv);
        phi[1] = (jm.transpose() * q_ddot_d).dot(&sv);
        if let Some(f) = &self.p.friction {
            for i in 0..4 {
                let v = q_dot_d[i];
                let c = (v / f.smoothing_rad_s).tanh();
                gamma[i] += self.theta[2 + i] * v + self.theta[6 + i] * c;
                // J_m[i,:]·s: how motor i's torque acts along s at the plate.
                let js = jm.row(i).transpose().dot(&sv);
                phi[2 + i] = v * js;
                phi[6 + i] = c * js;
            }
        }
        // paper eq. 9, corrected projection.
        for i in 0..self.n {
            self.theta[i] = self.bounds(i).step(self.theta[i], phi[i], self.dt);
        }
        Ok(gamma)
    }

    fn estimates(&self) -> &[f64] {
        &self.theta[..self.n]
    }

    fn estimate_names(&self) -> &'static [&'static str] {
        &NAMES[..self.n]
    }

    fn tunable(&self) -> Option<&dyn Tunable> {
        Some(&self.p)
    }

    fn tunable_mut(&mut self) -> Option<&mut dyn Tunable> {
        Some(&mut self.p)
    }
}

#[cfg(test)]
mod tests {
    use super::ParamBounds;

    const B: ParamBounds = ParamBounds {
        gamma: 2.0,
        min: 0.1,
        max: 1.0,
        delta: 0.1,
        initial: 0.5,
    };

    /// Eq. 9 as corrected: the plain gradient inside the bounds and whenever θ̂ moves inwards;
    /// moving outwards beyond a bound, the gradient scaled down linearly to zero across δ.
    #[test]
    fn the_projection_is_the_gradient_inside_and_fades_out_across_the_band() {
        for (theta, phi) in [
            (0.5, 1.0),
            (0.5, -1.0),
            (1.0, -3.0),
            (1.05, -3.0),
            (0.1, 2.0),
        ] {
            assert_eq!(B.rate(theta, phi), B.gamma * phi, "θ̂ = {theta}, φ = {phi}");
        }
        // outwards at the upper bound: full at b, half at b + δ/2, zero at b + δ
        assert_eq!(B.rate(1.0, 1.0), 2.0);
        assert!((B.rate(1.05, 1.0) - 1.0).abs() < 1e-12);
        assert!(B.rate(1.1, 1.0).abs() < 1e-12);
        // and at the lower bound
        assert_eq!(B.rate(0.1, -1.0), -2.0);
        assert!((B.rate(0.05, -1.0) + 1.0).abs() < 1e-12);
        assert!(B.rate(0.0, -1.0).abs() < 1e-12);
        // continuous in θ̂ at the bound
        let (below, above) = (B.rate(1.0 - 1e-9, 1.0), B.rate(1.0 + 1e-9, 1.0));
        assert!((below - above).abs() < 1e-6);
    }

    /// However large the steps and the regressor, the estimate never leaves [a − δ, b + δ],
    /// and it comes back inside as soon as the gradient points inwards.
    #[test]
    fn no_step_leaves_the_band_and_an_inward_gradient_brings_it_back() {
        let mut theta = B.initial;
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        for _ in 0..100_000 {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            let phi = (seed % 2001) as f64 / 10.0 - 100.0; // ±100
            theta = B.step(theta, phi, 1e-2);
            assert!(
                (B.min - B.delta..=B.max + B.delta).contains(&theta),
                "θ̂ = {theta} left the band"
            );
        }
        let mut theta = B.max + B.delta;
        for _ in 0..100 {
            theta = B.step(theta, -1.0, 1e-2);
        }
        assert!(theta < B.max, "θ̂ = {theta} did not come back inside");
    }
}
