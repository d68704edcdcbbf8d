//! The smooth stop: from the reference's position x₀, velocity v₀ and acceleration a₀ to rest,
//! so the acceleration stays continuous and the torque does not step (docs/model.md, "The
//! smooth stop").
//!
//! Of the quintics that start at (x₀, v₀, a₀) and end at rest (velocity and acceleration 0)
//! after T, the one with the least squared jerk has a free end point and so a zero t⁵ term
//! (the natural boundary condition of ∫ x⃛²): the quartic
//!
//!   x(t) = x₀ + v₀t + a₀t²/2 + c₃t³ + c₄t⁴,  c₃ = −(v₀/T² + 2a₀/(3T)),  c₄ = (v₀ + a₀T/2)/(2T³),
//!
//! which comes to rest at x₀ + v₀T/2 + a₀T²/12. Its acceleration is
//! a₀(1 − 4τ + 3τ²) − (6v₀/T)(τ − τ²), τ = t/T, so |ẍ| ≤ |a₀| + 1.5|v₀|/T; its jerk is linear in
//! t, −(6v₀/T² + 4a₀/T) at the start and 6v₀/T² + 2a₀/T at the end, so |x⃛| ≤ 6|v₀|/T² + 4|a₀|/T.
//! T is the shortest whole number of ticks (at least 2) with both bounds met: a deceleration
//! of at most a_stop beyond the acceleration it had, and a jerk of at most j_stop (the caller
//! gives the jerk of the motion it stops, so the stop changes the torque no faster than that
//! motion did):
//!
//!   T = max(1.5‖v₀‖/a_stop, (4‖a₀‖ + √(16‖a₀‖² + 24‖v₀‖·j_stop))/(2·j_stop)).

use r4_model::Vector3;

#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Stop {
    x0: Vector3<f64>,
    v0: Vector3<f64>,
    a0: Vector3<f64>,
    ticks: u64,
    /// T, s.
    t: f64,
}

impl Stop {
    /// The stop from (x₀, v₀, a₀), decelerating by at most `decel_mps2` (> 0) beyond ‖a₀‖,
    /// with a jerk of at most `jerk_mps3` (> 0).
    pub(crate) fn new(
        x0: Vector3<f64>,
        v0: Vector3<f64>,
        a0: Vector3<f64>,
        decel_mps2: f64,
        jerk_mps3: f64,
        dt: f64,
    ) -> Stop {
        let (v, a, j) = (v0.norm(), a0.norm(), jerk_mps3);
        let by_jerk = (4.0 * a + (16.0 * a * a + 24.0 * v * j).sqrt()) / (2.0 * j);
        let t = (1.5 * v / decel_mps2).max(if by_jerk.is_finite() { by_jerk } else { 0.0 });
        let ticks = ((t / dt).ceil() as u64).max(2);
        Stop {
            x0,
            v0,
            a0,
            ticks,
            t: ticks as f64 * dt,
        }
    }

    pub(crate) fn ticks(&self) -> u64 {
        self.ticks
    }

    /// Where it comes to rest.
    pub(crate) fn end_point(&self) -> Vector3<f64> {
        self.x0 + self.v0 * (self.t / 2.0) + self.a0 * (self.t * self.t / 12.0)
    }

    /// Position, velocity, acceleration `i` ticks after its start (at rest from T on).
    pub(crate) fn eval(&self, i: u64, dt: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        if i >= self.ticks {
            return (self.end_point(), Vector3::zeros(), Vector3::zeros());
        }
        let (t, tt) = (i as f64 * dt, self.t);
        let c3 = -(self.v0 / (tt * tt) + self.a0 * (2.0 / (3.0 * tt)));
        let c4 = (self.v0 + self.a0 * (tt / 2.0)) / (2.0 * tt * tt * tt);
        let x = self.x0 + self.v0 * t + self.a0 * (t * t / 2.0) + c3 * t.powi(3) + c4 * t.powi(4);
        let v = self.v0 + self.a0 * t + c3 * (3.0 * t * t) + c4 * (4.0 * t.powi(3));
        let a = self.a0 + c3 * (6.0 * t) + c4 * (12.0 * t * t);
        (x, v, a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_where_the_motion_is_and_ends_at_rest_within_the_bound() {
        let (x0, v0, a0) = (
            Vector3::new(0.01, -0.02, -0.55),
            Vector3::new(2.0, -1.0, 0.5),
            Vector3::new(-40.0, 30.0, 10.0),
        );
        let dt = 1e-4;
        let s = Stop::new(x0, v0, a0, 150.0, 20_000.0, dt);
        let (x, v, a) = s.eval(0, dt);
        assert_eq!((x, v, a), (x0, v0, a0));
        let n = s.ticks();
        // continuous into the rest at T
        let (x, v, a) = s.eval(n - 1, dt);
        let bound = a0.norm() + 150.0;
        assert!(v.norm() < 1e-3 && a.norm() < 0.05 * bound, "{v} {a}");
        assert!((x - s.end_point()).norm() < 1e-6);
        let mut prev = x0;
        for i in 0..=n {
            let (x, v, a) = s.eval(i, dt);
            assert!(
                a.norm() <= bound * (1.0 + 1e-9),
                "{} > {bound} at {i}",
                a.norm()
            );
            let da = (s.eval(i + 1, dt).2 - a).norm();
            assert!(
                da <= 20_000.0 * dt * (1.0 + 1e-9),
                "jerk {} at {i}",
                da / dt
            );
            // velocity is the derivative of the position (central difference)
            if i > 0 && i < n {
                let fd = (s.eval(i + 1, dt).0 - prev) / (2.0 * dt);
                assert!((fd - v).norm() < 1e-3, "{fd} vs {v}");
            }
            prev = x;
        }
        assert_eq!(s.eval(n + 5, dt).1, Vector3::zeros());
    }

    #[test]
    fn a_plate_at_rest_stops_where_it_is() {
        let x0 = Vector3::new(0.0, 0.0, -0.55);
        let s = Stop::new(x0, Vector3::zeros(), Vector3::zeros(), 150.0, 0.0, 1e-4);
        assert_eq!(s.ticks(), 2);
        assert_eq!(s.end_point(), x0);
    }
}
