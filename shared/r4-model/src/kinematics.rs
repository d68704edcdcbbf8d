//! Kinematics of R4 (docs/model.md, "Conventions and frames"): legs at α_i = i·π/2, tangential
//! motor axes, elbow-out branch.

use crate::Cholesky3;
use nalgebra::{Matrix3, Matrix3x4, Matrix4x3, Vector3, Vector4};
use serde::{Deserialize, Serialize};

/// Geometry of the robot, metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Geometry {
    /// Base radius to each actuator axis, r_b.
    pub r_b: f64,
    /// Plate radius to each forearm joint, r_tp.
    pub r_tp: f64,
    /// Arm length l.
    pub l: f64,
    /// Forearm length L.
    pub forearm: f64,
}

impl Geometry {
    /// The paper's R4 (l = 0.20 m is chosen, docs/model.md "Geometry and parameters"; the
    /// printed table lost it).
    pub const PAPER: Geometry = Geometry {
        r_b: 0.135,
        r_tp: 0.05,
        l: 0.20,
        forearm: 0.53,
    };
}

/// Why a kinematic computation has no answer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum KinError {
    /// Leg `leg` cannot reach the plate position `x`.
    Unreachable { x: [f64; 3], leg: usize },
    /// Arm and forearm of leg `leg` are (nearly) aligned at `x`: J_m is unbounded.
    Singular { x: [f64; 3], leg: usize },
    /// Forward kinematics did not converge from the given start.
    FkDiverged { q: [f64; 4] },
    /// `x` is not a point of the workspace at all: not finite, or not below the base plane
    /// (docs/model.md, "The workspace": it lies at z < 0; above it the closed form returns the
    /// joints of the mirror pose, whose FK is another point).
    OutsideWorkspace { x: [f64; 3] },
}

impl std::fmt::Display for KinError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            KinError::Unreachable { x, leg } => write!(
                f,
                "point ({:.4}, {:.4}, {:.4}) m is unreachable: leg {leg} cannot reach it",
                x[0], x[1], x[2]
            ),
            KinError::Singular { x, leg } => write!(
                f,
                "point ({:.4}, {:.4}, {:.4}) m is at a serial singularity of leg {leg} \
                 (arm and forearm aligned)",
                x[0], x[1], x[2]
            ),
            KinError::FkDiverged { q } => write!(
                f,
                "forward kinematics did not converge for q = ({:.6}, {:.6}, {:.6}, {:.6}) rad",
                q[0], q[1], q[2], q[3]
            ),
            KinError::OutsideWorkspace { x } if x.iter().all(|v| v.is_finite()) => write!(
                f,
                "point ({:.4}, {:.4}, {:.4}) m is unreachable: outside the workspace, which lies \
                 below the base (z < 0)",
                x[0], x[1], x[2]
            ),
            KinError::OutsideWorkspace { x } => write!(
                f,
                "point ({}, {}, {}) m is unreachable: not a finite position",
                x[0], x[1], x[2]
            ),
        }
    }
}

impl std::error::Error for KinError {}

/// Everything the controllers need at one plate position: joints, J_m and H.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointPoint {
    pub q: Vector4<f64>,
    pub jm: Matrix4x3<f64>,
    pub h: Matrix3x4<f64>,
}

/// The legs' geometry at one plate position, computed once and shared by J_m, J̇_m and q.
///
/// IK gives cos q_i and sin q_i with square roots only: with φ = atan2(b, a) and
/// ψ = acos(K/ρ), q = φ − ψ, so cos q = (aK + b·√(ρ² − K²))/ρ² and sin q = (bK − a·√(ρ² − K²))/ρ².
/// The simulator's RK4 needs J_m and J̇_m four times per tick but q itself only once.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub x: Vector3<f64>,
    sin_q: [f64; 4],
    cos_q: [f64; 4],
    /// Forearm vectors n_i = C_i − B_i.
    n: [Vector3<f64>; 4],
    /// Arm directions e_i and their derivatives w_i = ∂e_i/∂q_i.
    e: [Vector3<f64>; 4],
    w: [Vector3<f64>; 4],
    /// s_i = l·(n_i·w_i).
    s: [f64; 4],
    l: f64,
}

impl Pose {
    /// Joint positions (one atan2 per leg).
    pub fn q(&self) -> Vector4<f64> {
        Vector4::from_fn(|i, _| self.sin_q[i].atan2(self.cos_q[i]))
    }

    /// J_m: row i is n_iᵀ / s_i.
    #[inline]
    pub fn jm(&self) -> Matrix4x3<f64> {
        let mut jm = Matrix4x3::zeros();
        for i in 0..4 {
            jm.set_row(i, &(self.n[i].transpose() / self.s[i]));
        }
        jm
    }

    /// J̇_m for plate velocity ẋ (the formula of [`Robot::jm_dot`]).
    #[inline]
    pub fn jm_dot(&self, x_dot: &Vector3<f64>) -> Matrix4x3<f64> {
        let mut out = Matrix4x3::zeros();
        for i in 0..4 {
            let (n, w, s) = (self.n[i], self.w[i], self.s[i]);
            let q_dot = n.dot(x_dot) / s;
            let n_dot = x_dot - w * (self.l * q_dot);
            // ẇ = −q̇·e
            let s_dot = self.l * (n_dot.dot(&w) - q_dot * n.dot(&self.e[i]));
            out.set_row(
                i,
                &(n_dot.transpose() / s - n.transpose() * (s_dot / (s * s))),
            );
        }
        out
    }
}

/// The robot's kinematics with its leg frames precomputed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Robot {
    pub geometry: Geometry,
    /// u_i = (cos α_i, sin α_i, 0).
    u: [Vector3<f64>; 4],
}

/// |s_i| = l·|n_i·w_i| below this fraction of l·L counts as singular.
const SINGULAR_FRACTION: f64 = 1e-6;
const FK_MAX_ITER: usize = 50;

impl Robot {
    pub fn new(geometry: Geometry) -> Robot {
        let u = std::array::from_fn(|i| {
            let a = i as f64 * std::f64::consts::FRAC_PI_2;
            // Exact axes: cos(π/2) is 6e-17 in floating point, and the symmetric legs should be
            // exactly symmetric so that round trips are not biased by that residue.
            let (s, c) = match i {
                0 => (0.0, 1.0),
                1 => (1.0, 0.0),
                2 => (0.0, -1.0),
                3 => (-1.0, 0.0),
                _ => a.sin_cos(),
            };
            Vector3::new(c, s, 0.0)
        });
        Robot { geometry, u }
    }

    pub fn paper() -> Robot {
        Robot::new(Geometry::PAPER)
    }

    /// Leg direction u_i.
    pub fn u(&self, i: usize) -> Vector3<f64> {
        self.u[i]
    }

    /// Arm direction e_i(q_i) = cos q_i·u_i − sin q_i·z, from `sc` = q_i.sin_cos() (each
    /// function below takes it computed once per leg).
    #[inline]
    fn e(&self, i: usize, (s, c): (f64, f64)) -> Vector3<f64> {
        Vector3::new(c * self.u[i].x, c * self.u[i].y, -s)
    }

    /// w_i = ∂e_i/∂q_i = −sin q_i·u_i − cos q_i·z.
    #[inline]
    fn w(&self, i: usize, (s, c): (f64, f64)) -> Vector3<f64> {
        Vector3::new(-s * self.u[i].x, -s * self.u[i].y, -c)
    }

    /// Elbow B_i = A_i + l·e_i(q_i).
    pub fn elbow(&self, i: usize, q: f64) -> Vector3<f64> {
        self.elbow_at(i, q.sin_cos())
    }

    #[inline]
    fn elbow_at(&self, i: usize, sc: (f64, f64)) -> Vector3<f64> {
        self.u[i] * self.geometry.r_b + self.e(i, sc) * self.geometry.l
    }

    /// Forearm vector n_i = C_i − B_i for plate position `x`.
    #[inline]
    fn forearm_vec(&self, i: usize, sc: (f64, f64), x: &Vector3<f64>) -> Vector3<f64> {
        x + self.u[i] * self.geometry.r_tp - self.elbow_at(i, sc)
    }

    /// Leg i's IK equation a·cos q + b·sin q = K at plate position x (docs/model.md,
    /// "Inverse kinematics"):
    /// d = x − (r_b − r_tp)·u_i, a = d·u_i, b = −d·z, K = (‖d‖² + l² − L²)/(2l). Returns (d, a, b, K).
    #[inline]
    fn leg_equation(&self, i: usize, x: &Vector3<f64>) -> (Vector3<f64>, f64, f64, f64) {
        let g = &self.geometry;
        let d = x - self.u[i] * (g.r_b - g.r_tp);
        let k = (d.norm_squared() + g.l * g.l - g.forearm * g.forearm) / (2.0 * g.l);
        (d, d.dot(&self.u[i]), -d.z, k)
    }

    /// The closed forms hold only for finite points below the base plane.
    fn in_half_space(x: &Vector3<f64>) -> Result<(), KinError> {
        if x.iter().all(|v| v.is_finite()) && x.z < 0.0 {
            Ok(())
        } else {
            Err(KinError::OutsideWorkspace { x: (*x).into() })
        }
    }

    /// Inverse kinematics, closed form, working (elbow-out) branch.
    // `!(a <= b)` is also true for NaN: it refuses both at once.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub fn ik(&self, x: &Vector3<f64>) -> Result<Vector4<f64>, KinError> {
        Self::in_half_space(x)?;
        let mut q = Vector4::zeros();
        for i in 0..4 {
            let (_, a, b, k) = self.leg_equation(i, x);
            let rho = (a * a + b * b).sqrt();
            // also catches the overflow of a huge but finite point (inf ≤ inf would pass)
            if !(k.abs() <= rho) || !rho.is_finite() {
                return Err(KinError::Unreachable {
                    x: (*x).into(),
                    leg: i,
                });
            }
            q[i] = b.atan2(a) - (k / rho).acos();
            if !q[i].is_finite() {
                return Err(KinError::Unreachable {
                    x: (*x).into(),
                    leg: i,
                });
            }
        }
        Ok(q)
    }

    /// IK (as sines and cosines), forearm vectors and s_i at `x`, for J_m and J̇_m.
    // `!(a <= b)` is also true for NaN: it refuses both at once.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub fn pose(&self, x: &Vector3<f64>) -> Result<Pose, KinError> {
        Self::in_half_space(x)?;
        let g = &self.geometry;
        let mut p = Pose {
            x: *x,
            sin_q: [0.0; 4],
            cos_q: [0.0; 4],
            n: [Vector3::zeros(); 4],
            e: [Vector3::zeros(); 4],
            w: [Vector3::zeros(); 4],
            s: [0.0; 4],
            l: g.l,
        };
        for i in 0..4 {
            let u = self.u[i];
            let (d, a, b, k) = self.leg_equation(i, x);
            let rho2 = a * a + b * b;
            let disc = rho2 - k * k;
            if !(disc >= 0.0) {
                return Err(KinError::Unreachable {
                    x: (*x).into(),
                    leg: i,
                });
            }
            let r = disc.sqrt();
            let (c, sn) = ((a * k + b * r) / rho2, (b * k - a * r) / rho2);
            let e = Vector3::new(c * u.x, c * u.y, -sn);
            let w = Vector3::new(-sn * u.x, -sn * u.y, -c);
            let n = d - e * g.l;
            let s = g.l * n.dot(&w);
            if s.abs() < SINGULAR_FRACTION * g.l * g.forearm {
                return Err(KinError::Singular {
                    x: (*x).into(),
                    leg: i,
                });
            }
            p.sin_q[i] = sn;
            p.cos_q[i] = c;
            p.n[i] = n;
            p.e[i] = e;
            p.w[i] = w;
            p.s[i] = s;
        }
        Ok(p)
    }

    /// Inverse Jacobian J_m at a consistent pair (q, x): row i is n_iᵀ / s_i, s_i = l·(n_i·w_i).
    pub fn jm(&self, q: &Vector4<f64>, x: &Vector3<f64>) -> Result<Matrix4x3<f64>, KinError> {
        let g = &self.geometry;
        let mut jm = Matrix4x3::zeros();
        for i in 0..4 {
            let sc = q[i].sin_cos();
            let n = self.forearm_vec(i, sc, x);
            let s = g.l * n.dot(&self.w(i, sc));
            if s.abs() < SINGULAR_FRACTION * g.l * g.forearm {
                return Err(KinError::Singular {
                    x: (*x).into(),
                    leg: i,
                });
            }
            jm.set_row(i, &(n.transpose() / s));
        }
        Ok(jm)
    }

    /// J̇_m at (q, x) moving with plate velocity ẋ (docs/model.md, "Jacobians"):
    /// ṅ = ẋ − l·q̇·w, ẇ = −q̇·e, ṡ = l·(ṅ·w + n·ẇ), J̇_m[i] = ṅᵀ/s − nᵀ·ṡ/s².
    pub fn jm_dot(
        &self,
        q: &Vector4<f64>,
        x: &Vector3<f64>,
        x_dot: &Vector3<f64>,
    ) -> Result<Matrix4x3<f64>, KinError> {
        let g = &self.geometry;
        let mut out = Matrix4x3::zeros();
        for i in 0..4 {
            let sc = q[i].sin_cos();
            let n = self.forearm_vec(i, sc, x);
            let w = self.w(i, sc);
            let s = g.l * n.dot(&w);
            if s.abs() < SINGULAR_FRACTION * g.l * g.forearm {
                return Err(KinError::Singular {
                    x: (*x).into(),
                    leg: i,
                });
            }
            let q_dot = n.dot(x_dot) / s;
            let n_dot = x_dot - w * (g.l * q_dot);
            let w_dot = -self.e(i, sc) * q_dot;
            let s_dot = g.l * (n_dot.dot(&w) + n.dot(&w_dot));
            out.set_row(
                i,
                &(n_dot.transpose() / s - n.transpose() * (s_dot / (s * s))),
            );
        }
        Ok(out)
    }

    /// H = J_m⁺ = (J_mᵀ J_m)⁻¹ J_mᵀ. J_m has full column rank away from singularities.
    pub fn h(jm: &Matrix4x3<f64>) -> Matrix3x4<f64> {
        let jtj: Matrix3<f64> = jm.transpose() * jm;
        // jtj is symmetric positive definite wherever jm is defined; Cholesky is cheap and exact
        // enough, with a general inverse as the fallback for badly conditioned poses.
        match Cholesky3::new(&jtj) {
            Some(c) => c.inverse() * jm.transpose(),
            None => jtj.try_inverse().unwrap_or_else(Matrix3::zeros) * jm.transpose(),
        }
    }

    /// IK, J_m and H at a plate position.
    pub fn joint_point(&self, x: &Vector3<f64>) -> Result<JointPoint, KinError> {
        let q = self.ik(x)?;
        let jm = self.jm(&q, x)?;
        Ok(JointPoint {
            q,
            jm,
            h: Robot::h(&jm),
        })
    }

    /// Forward kinematics: Gauss–Newton on the four sphere equations ‖x − S_i‖² = L², with
    /// S_i = B_i(q_i) − r_tp·u_i, started from `guess` (the previous sample when tracking).
    /// With four legs and three unknowns the answer is the least-squares point, which is exact
    /// for consistent joints.
    pub fn fk(&self, q: &Vector4<f64>, guess: &Vector3<f64>) -> Result<Vector3<f64>, KinError> {
        let g = &self.geometry;
        let centres: [Vector3<f64>; 4] =
            std::array::from_fn(|i| self.elbow(i, q[i]) - self.u[i] * g.r_tp);
        let l2 = g.forearm * g.forearm;
        let mut x = *guess;
        for _ in 0..FK_MAX_ITER {
            let mut jtj = Matrix3::<f64>::zeros();
            let mut jtf = Vector3::<f64>::zeros();
            for c in &centres {
                let r = x - c;
                let f = r.norm_squared() - l2;
                let row = r * 2.0;
                jtj += row * row.transpose();
                jtf += row * f;
            }
            let Some(chol) = Cholesky3::new(&jtj) else {
                return Err(KinError::FkDiverged { q: (*q).into() });
            };
            let step = chol.solve(&jtf);
            x -= step;
            if !x.iter().all(|v| v.is_finite()) {
                return Err(KinError::FkDiverged { q: (*q).into() });
            }
            // Gauss–Newton converges quadratically on this (near) zero-residual problem: after a
            // step of 1e-10 m the remaining error is of order 1e-20 m, far below rounding.
            if step.amax() <= 1e-10 {
                // The elbow-out branch puts the plate below the elbows; a start on the wrong side
                // may converge to the mirror solution.
                if x.z < 0.0 {
                    return Ok(x);
                }
                return Err(KinError::FkDiverged { q: (*q).into() });
            }
        }
        // Least-squares problems with inconsistent joints (quantised encoders) still converge
        // to rounding noise above; a residual step larger than a nanometre means no convergence.
        Err(KinError::FkDiverged { q: (*q).into() })
    }

    /// Is `x` reachable with every leg at least `margin` (0..1) away from its reach limit and
    /// from the serial singularity? Returns the first failing leg's error.
    // `!(a <= b)` is also true for NaN: it refuses both at once.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub fn check_reachable(&self, x: &Vector3<f64>, margin: f64) -> Result<(), KinError> {
        Self::in_half_space(x)?;
        let g = &self.geometry;
        for i in 0..4 {
            let (_, a, b, k) = self.leg_equation(i, x);
            let rho = (a * a + b * b).sqrt();
            if !(k.abs() <= rho * (1.0 - margin)) || !rho.is_finite() {
                return Err(KinError::Unreachable {
                    x: (*x).into(),
                    leg: i,
                });
            }
        }
        let q = self.ik(x)?;
        for i in 0..4 {
            let sc = q[i].sin_cos();
            let n = self.forearm_vec(i, sc, x);
            let cos = n.dot(&self.w(i, sc)) / g.forearm;
            if cos.abs() < margin {
                return Err(KinError::Singular {
                    x: (*x).into(),
                    leg: i,
                });
            }
        }
        Ok(())
    }
}
