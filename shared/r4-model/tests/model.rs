//! The model against independent references: round trips, finite differences, the paper's
//! dynamics identity.

use r4_model::*;

fn workspace_grid() -> Vec<Vector3<f64>> {
    // The workspace of docs/model.md: a cylinder r ≤ 0.30 m, 0.10 m high around z = −0.55.
    let mut pts = Vec::new();
    for iz in 0..=10 {
        let z = -0.60 + 0.01 * iz as f64;
        for ir in 0..=6 {
            let r = 0.05 * ir as f64;
            let n_a = if ir == 0 { 1 } else { 16 };
            for ia in 0..n_a {
                let a = ia as f64 * std::f64::consts::TAU / n_a as f64;
                pts.push(Vector3::new(r * a.cos(), r * a.sin(), z));
            }
        }
    }
    pts
}

#[test]
fn ik_matches_the_spec_at_the_centre() {
    let q = Robot::paper().ik(&Vector3::new(0.0, 0.0, -0.55)).unwrap();
    for i in 0..4 {
        assert!(
            (q[i].to_degrees() - 26.8).abs() < 0.05,
            "q[{i}] = {}°",
            q[i].to_degrees()
        );
    }
}

#[test]
fn fk_inverts_ik_over_workspace() {
    let r = Robot::paper();
    let mut worst: f64 = 0.0;
    for p in workspace_grid() {
        let q = r.ik(&p).unwrap_or_else(|e| panic!("{e}"));
        // Cold start from the centre, as after power-up, and warm start from a nearby point.
        for guess in [
            Vector3::new(0.0, 0.0, -0.55),
            p + Vector3::new(1e-3, -1e-3, 1e-3),
        ] {
            let x = r.fk(&q, &guess).unwrap_or_else(|e| panic!("{e} at {p:?}"));
            worst = worst.max((x - p).amax());
        }
    }
    assert!(worst <= 1e-12, "worst FK(IK(P)) error {worst:e} m");
}

#[test]
fn ik_refuses_unreachable_points() {
    let r = Robot::paper();
    for p in [
        Vector3::new(0.0, 0.0, -0.9),
        Vector3::new(0.8, 0.0, -0.5),
        Vector3::new(0.0, 0.0, 0.3),
    ] {
        match r.ik(&p) {
            Err(KinError::Unreachable { .. } | KinError::OutsideWorkspace { .. }) => {}
            other => panic!("{p:?}: expected unreachable, got {other:?}"),
        }
    }
    let msg = r.ik(&Vector3::new(0.0, 0.0, -0.9)).unwrap_err().to_string();
    assert!(msg.contains("unreachable"), "{msg}");
}

#[test]
fn jm_equals_central_finite_differences() {
    let r = Robot::paper();
    let eps = 1e-6;
    for p in workspace_grid().into_iter().step_by(7) {
        let q = r.ik(&p).unwrap();
        let jm = r.jm(&q, &p).unwrap();
        for j in 0..3 {
            let mut dp = Vector3::zeros();
            dp[j] = eps;
            let col = (r.ik(&(p + dp)).unwrap() - r.ik(&(p - dp)).unwrap()) / (2.0 * eps);
            for i in 0..4 {
                let err = (jm[(i, j)] - col[i]).abs();
                assert!(
                    err < 1e-6 * (1.0 + col[i].abs()),
                    "J_m[{i},{j}] at {p:?}: {} vs {}",
                    jm[(i, j)],
                    col[i]
                );
            }
        }
    }
}

#[test]
fn jm_dot_equals_central_finite_differences() {
    let r = Robot::paper();
    let eps = 1e-6;
    let v = Vector3::new(1.3, -0.7, 0.4);
    for p in workspace_grid().into_iter().step_by(5) {
        let q = r.ik(&p).unwrap();
        let jd = r.jm_dot(&q, &p, &v).unwrap();
        let at = |s: f64| {
            let x = p + v * s;
            r.jm(&r.ik(&x).unwrap(), &x).unwrap()
        };
        let fd = (at(eps) - at(-eps)) / (2.0 * eps);
        let err = (jd - fd).amax();
        assert!(
            err < 1e-5 * (1.0 + fd.amax()),
            "J̇_m at {p:?}: error {err:e}"
        );
    }
}

#[test]
fn h_is_a_left_inverse_of_jm() {
    let r = Robot::paper();
    for p in workspace_grid().into_iter().step_by(11) {
        let jp = r.joint_point(&p).unwrap();
        let eye = jp.h * jp.jm;
        assert!((eye - Matrix3::identity()).amax() < 1e-12);
    }
}

#[test]
fn direct_dynamics_inverts_inverse_dynamics() {
    let r = Robot::paper();
    let mass = MassModel {
        m_tot: 0.825,
        i_tot: 0.012,
    };
    let x_dot = Vector3::new(0.8, -1.1, 0.3);
    let x_ddot = Vector3::new(120.0, -80.0, 35.0);
    for p in workspace_grid().into_iter().step_by(9) {
        let jp = r.joint_point(&p).unwrap();
        let jd = r.jm_dot(&jp.q, &p, &x_dot).unwrap();
        let gamma = inverse_dynamics(&mass, &jp.jm, &jp.h, &jd, &x_dot, &x_ddot);
        let back = direct_dynamics(&mass, &jp.jm, &jd, &x_dot, &gamma, &Vector3::zeros());
        assert!((back - x_ddot).amax() < 1e-9, "at {p:?}: {back:?}");
    }
}

#[test]
fn null_space_torques_do_not_move_the_plate() {
    let r = Robot::paper();
    let mass = MassModel {
        m_tot: 0.825,
        i_tot: 0.012,
    };
    let p = Vector3::new(0.1, -0.05, -0.56);
    let jp = r.joint_point(&p).unwrap();
    // The null space of J_mᵀ (4×3ᵀ = 3×4) is one-dimensional: the internal force direction.
    // I − J_m H projects onto range(J_m)^⊥ = null(J_mᵀ).
    let proj = Matrix4::identity() - jp.jm * jp.h;
    let null = (proj * Vector4::new(1.0, -0.3, 0.7, 0.2)).normalize();
    assert!((jp.jm.transpose() * null).amax() < 1e-12);
    let a = direct_dynamics(
        &mass,
        &jp.jm,
        &Matrix4x3::zeros(),
        &Vector3::zeros(),
        &(null * 50.0),
        &Vector3::zeros(),
    );
    assert!(a.amax() < 1e-9, "{a:?}");
}

#[test]
fn reachability_check_flags_edges() {
    let r = Robot::paper();
    assert!(
        r.check_reachable(&Vector3::new(0.0, 0.0, -0.55), 0.02)
            .is_ok()
    );
    assert!(
        r.check_reachable(&Vector3::new(0.0, 0.0, -0.9), 0.02)
            .is_err()
    );
}

#[test]
fn pose_agrees_with_ik_jm_and_jm_dot() {
    let r = Robot::paper();
    let v = Vector3::new(-0.9, 1.7, 0.6);
    for p in workspace_grid() {
        let pose = r.pose(&p).unwrap();
        let q = r.ik(&p).unwrap();
        assert!((pose.q() - q).amax() < 1e-12, "q at {p:?}");
        assert!(
            (pose.jm() - r.jm(&q, &p).unwrap()).amax() < 1e-10,
            "J_m at {p:?}"
        );
        assert!(
            (pose.jm_dot(&v) - r.jm_dot(&q, &p, &v).unwrap()).amax() < 1e-9,
            "J̇_m at {p:?}"
        );
    }
    assert!(matches!(
        r.pose(&Vector3::new(0.0, 0.0, -0.95)),
        Err(KinError::Unreachable { .. })
    ));
}

/// Every point IK accepts, anywhere (not only the working cylinder), is one FK returns to: a
/// point above the base, a huge one or a non-finite one is refused instead of answered with the
/// mirror pose or NaN (issue 12, defects 2 and 3).
#[test]
fn every_point_ik_accepts_round_trips_and_the_rest_is_refused() {
    let r = Robot::paper();
    let mut accepted = 0;
    for ix in -16..=16 {
        for iy in -16..=16 {
            for iz in -24..=12 {
                let p = Vector3::new(0.05 * ix as f64, 0.05 * iy as f64, 0.05 * iz as f64);
                let Ok(q) = r.ik(&p) else {
                    continue;
                };
                accepted += 1;
                assert!(p.z < 0.0, "IK accepted {p:?} above the base");
                let x = r.fk(&q, &p).unwrap_or_else(|e| panic!("{e} at {p:?}"));
                assert!((x - p).amax() < 1e-9, "FK(IK({p:?})) = {x:?}");
            }
        }
    }
    assert!(accepted > 1000, "only {accepted} points accepted");
    for p in [
        Vector3::new(0.0, 0.0, 0.55),
        Vector3::new(0.0, 0.0, 0.0),
        Vector3::new(0.0, 0.0, -1e155),
        Vector3::new(0.0, 0.0, f64::NAN),
        Vector3::new(f64::INFINITY, 0.0, -0.55),
    ] {
        let e = r.ik(&p).expect_err("must be refused");
        assert!(e.to_string().contains("unreachable"), "{e}");
        assert!(r.check_reachable(&p, 0.0).is_err(), "{p:?}");
        assert!(r.pose(&p).is_err(), "{p:?}");
    }
}
