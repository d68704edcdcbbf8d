//! The R4 robot model: a Delta-like parallel robot with 3 translations and 4 revolute motors.
//!
//! Pure math, no I/O: closed-form inverse kinematics, Gauss–Newton forward kinematics, the
//! inverse Jacobian J_m and its derivative, the pseudo-inverse H, and the simplified direct and
//! inverse dynamics of the paper (eq. 1 corrected, eq. 2). Conventions follow docs/model.md
//! ("Conventions and frames") exactly; outside tools check numbers against them.
//!
//! Glossary (the paper's symbols):
//! - `q`: motor (joint) positions, rad, q = 0 horizontal outward, q > 0 down.
//! - `x`: travelling-plate position in the base frame, m, z up, workspace at z < 0.
//! - `jm`: inverse Jacobian J_m (4×3), q̇ = J_m ẋ. `jm_dot`: its time derivative J̇_m.
//! - `h`: H = J_m⁺ = (J_mᵀ J_m)⁻¹ J_mᵀ (3×4), ẋ = H q̇.
//! - `m_tot`, `i_tot`: moving mass at the plate (kg) and per-actuator inertia (kg·m²).
//!
//! Every function allocates nothing: nalgebra fixed-size types throughout.

mod cholesky;
mod dynamics;
mod kinematics;

pub use cholesky::Cholesky3;
pub use dynamics::{MassModel, direct_dynamics, inverse_dynamics};
pub use kinematics::{Geometry, JointPoint, KinError, Pose, Robot};

pub use nalgebra::{Matrix3, Matrix3x4, Matrix4, Matrix4x3, Vector3, Vector4};

/// Number of motors.
pub const N: usize = 4;
/// Number of Cartesian degrees of freedom.
pub const M: usize = 3;
