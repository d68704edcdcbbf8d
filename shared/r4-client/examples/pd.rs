//! A controller of its own in Rust: the dual-space PD with the model's feedforward,
//! Γ = Hᵀ(K_p e + K_d ė + K_ffc ẍ_d) + K_ffj q̈_d, e = H(q_d − q), ė = H(q̇_d − q̇)
//! (r4's feedforward law without its integral). Run it as an instance
//! (`law = "external"`, `command = ["/path/to/pd"]`, gains in `[params]`), or by hand:
//! `R4_CONTROLLER=rust-pd cargo run -p r4-client --example pd` (built-in gains and robot).

use r4_client::{Client, ClientError, Options};
use r4_model::{Robot, Vector3, Vector4};

fn main() -> Result<(), ClientError> {
    let opts = Options::from_env()?;
    let gain = |key, default| match opts.params.get(key) {
        None => Ok(default),
        Some(_) => opts.param_f64(key),
    };
    let (kp, kd) = (gain("kp", 8000.0)?, gain("kd", 40.0)?);
    let (k_ffc, k_ffj) = (gain("k_ffc", 0.825)?, gain("k_ffj", 0.012)?);
    let robot = opts.robot.robot();
    let mut client = Client::open(&opts)?;
    eprintln!(
        "pd: controller {} up in namespace {}",
        opts.name, opts.namespace
    );
    while let Some(tick) = client.next_tick()? {
        let (s, r) = (&tick.state, &tick.reference);
        let q = Vector4::from(s.q);
        // No answer at a singular pose: send nothing, and the driver holds.
        let Ok(jm) = robot.jm(&q, &Vector3::from(s.x)) else {
            continue;
        };
        let h = Robot::h(&jm);
        let e = h * (Vector4::from(r.q_d) - q);
        let e_dot = h * (Vector4::from(r.q_dot_d) - Vector4::from(s.q_dot));
        let f = e * kp + e_dot * kd + Vector3::from(r.x_ddot_d) * k_ffc;
        let torque = h.transpose() * f + Vector4::from(r.q_ddot_d) * k_ffj;
        client.send(&tick, torque.into(), &[])?;
    }
    Ok(())
}
