//! Simplified rigid-body dynamics of R4 (paper eqs. 1–2; eq. 1 corrected as in docs/model.md,
//! "Dynamics").
//!
//! The design model neglects joint friction, forearm inertia and gravity, and splits each
//! forearm's mass between elbow and plate: M_T = M_tot·I₃ at the plate, I_T = I_tot·I₄ at the
//! motors.

use crate::Cholesky3;
use nalgebra::{Matrix3, Matrix3x4, Matrix4x3, Vector3, Vector4};
use serde::{Deserialize, Serialize};

/// The two inertial parameters of the model.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MassModel {
    /// M_tot: plate plus half forearms (plus payload), kg.
    pub m_tot: f64,
    /// I_tot = I_act + I_arm per actuator, kg·m².
    pub i_tot: f64,
}

/// Direct dynamics, corrected eq. 1:
/// ẍ = (M_T + J_mᵀ I_T J_m)⁻¹ (J_mᵀ (Γ − I_T J̇_m ẋ) + f_ext),
/// with `f_ext` an external force on the plate (gravity, when simulated).
pub fn direct_dynamics(
    mass: &MassModel,
    jm: &Matrix4x3<f64>,
    jm_dot: &Matrix4x3<f64>,
    x_dot: &Vector3<f64>,
    gamma: &Vector4<f64>,
    f_ext: &Vector3<f64>,
) -> Vector3<f64> {
    let jt = jm.transpose();
    let a: Matrix3<f64> = Matrix3::from_diagonal_element(mass.m_tot) + jt * jm * mass.i_tot;
    let rhs = jt * (gamma - jm_dot * x_dot * mass.i_tot) + f_ext;
    // `a` is symmetric positive definite for positive masses.
    match Cholesky3::new(&a) {
        Some(c) => c.solve(&rhs),
        None => a
            .try_inverse()
            .map(|inv| inv * rhs)
            .unwrap_or_else(Vector3::zeros),
    }
}

/// Minimum-norm inverse dynamics, eq. 2: Γ = Hᵀ M_T ẍ + I_T q̈, q̈ = J_m ẍ + J̇_m ẋ.
pub fn inverse_dynamics(
    mass: &MassModel,
    jm: &Matrix4x3<f64>,
    h: &Matrix3x4<f64>,
    jm_dot: &Matrix4x3<f64>,
    x_dot: &Vector3<f64>,
    x_ddot: &Vector3<f64>,
) -> Vector4<f64> {
    let q_ddot = jm * x_ddot + jm_dot * x_dot;
    h.transpose() * (x_ddot * mass.m_tot) + q_ddot * mass.i_tot
}
