//! `r4 kin` as outside tools use it: JSON in the conventions of docs/model.md, errors that say
//! why.

use std::process::{Command, Stdio};

use r4_system_tests::*;

fn arr(v: &serde_json::Value, key: &str) -> Vec<f64> {
    v[key]
        .as_array()
        .unwrap_or_else(|| panic!("{key}: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn ik_fk_and_jacobian_from_the_command_line_agree_with_each_other() {
    let q = arr(&r4_json(&["kin", "ik", "0", "0", "-0.55"]), "q");
    assert_eq!(q.len(), 4);
    for qi in &q {
        assert!((qi.to_degrees() - 26.8).abs() < 0.05, "{q:?}");
    }
    let p = [0.07, -0.12, -0.53];
    let ps: Vec<String> = p.iter().map(|v| v.to_string()).collect();
    let q = arr(&r4_json(&["kin", "ik", &ps[0], &ps[1], &ps[2]]), "q");
    let qs: Vec<String> = q.iter().map(|v| format!("{v:.17e}")).collect();
    let x = arr(
        &r4_json(&["kin", "fk", &qs[0], &qs[1], &qs[2], &qs[3]]),
        "x",
    );
    for i in 0..3 {
        assert!((x[i] - p[i]).abs() < 1e-12, "FK(IK(P)) = {x:?}, P = {p:?}");
    }
    // Each column of J_m is ∂q/∂x_j: central differences of `r4 kin ik`.
    let jm = r4_json(&["kin", "jacobian", &ps[0], &ps[1], &ps[2]]);
    let rows = jm["jm"].as_array().unwrap();
    assert_eq!(rows.len(), 4);
    let h = 1e-6;
    for j in 0..3 {
        let mut a = p;
        let mut b = p;
        a[j] += h;
        b[j] -= h;
        let qa = arr(
            &r4_json(&[
                "kin",
                "ik",
                &a[0].to_string(),
                &a[1].to_string(),
                &a[2].to_string(),
            ]),
            "q",
        );
        let qb = arr(
            &r4_json(&[
                "kin",
                "ik",
                &b[0].to_string(),
                &b[1].to_string(),
                &b[2].to_string(),
            ]),
            "q",
        );
        for i in 0..4 {
            let fd = (qa[i] - qb[i]) / (2.0 * h);
            let v = rows[i][j].as_f64().unwrap();
            assert!(
                (v - fd).abs() < 1e-5 * (1.0 + fd.abs()),
                "J_m[{i}][{j}] = {v}, finite difference {fd}"
            );
        }
    }
}

#[test]
fn an_unreachable_point_exits_non_zero_and_says_unreachable() {
    let out = Command::new(bin("r4"))
        .args(["kin", "ik", "0", "0", "-0.95", "--json"])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("unreachable"), "{err}");
}
