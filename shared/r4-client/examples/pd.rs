//! A controller of its own in Rust: the dual-space PD with the model's feedforward,
//! Γ = Hᵀ(K_p e + K_d ė + K_ffc ẍ_d) + K_ffj q̈_d, e = H(q_d − q), ė = H(q̇_d − q̇)
//! (r4's feedforward law without its integral). Run it as an instance
//! (`law = "external"`, `command = ["/path/to/pd"]`, gains in `[params]`), or by hand:
//! `R4_CONTROLLER=rust-pd cargo run -p r4-client --example pd` (built-in gains and robot).
//! Its gains are live: `r4 param set rust-pd kp 9000`.

use r4_client::{Client, ClientError, Gain, Options};
use r4_model::{Robot, Vector3, Vector4};

/// The live gains: key, unit, bounds of a change (a file's `[tunable]` may override them).
static GAINS: [Gain; 4] = [
    Gain::new("kp", "N/m", 0.0, 40_000.0),
    Gain::new("kd", "N·s/m", 0.0, 400.0),
    Gain::new("k_ffc", "kg", 0.0, 5.0),
    Gain::new("k_ffj", "kg·m²", 0.0, 0.1),
];

fn main() -> Result<(), ClientError> {
    r4_client::init_logging(); // each gain change is a line of the journal
    let opts = Options::from_env()?;
    let robot = opts.robot.robot();
    let mut client = Client::open(&opts)?;
    // values from [params], else these
    client.serve_gains(&GAINS, &[8000.0, 40.0, 0.825, 0.012], &opts)?;
    eprintln!(
        "pd: controller {} up in namespace {}",
        opts.name, opts.namespace
    );
    while let Some(tick) = client.next_tick()? {
        let (s, r, g) = (&tick.state, &tick.reference, client.gains());
        let (kp, kd, k_ffc, k_ffj) = (g[0], g[1], g[2], g[3]);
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
