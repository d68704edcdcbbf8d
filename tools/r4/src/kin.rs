//! `r4 kin`: the model's kinematics from the command line (also used by outside checkers).

use clap::{Args, Subcommand};
use r4_model::{Vector3, Vector4};

use crate::ConfigArgs;

#[derive(Args)]
pub struct KinArgs {
    #[command(subcommand)]
    cmd: KinCmd,
    #[command(flatten)]
    config: ConfigArgs,
}

/// A plate position on the command line, metres.
#[derive(Args)]
struct Point {
    #[arg(allow_negative_numbers = true)]
    x: f64,
    #[arg(allow_negative_numbers = true)]
    y: f64,
    #[arg(allow_negative_numbers = true)]
    z: f64,
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand)]
enum KinCmd {
    /// Joint positions (rad) of a plate position (m).
    Ik(Point),
    /// Plate position (m) of joint positions (rad).
    Fk {
        #[arg(allow_negative_numbers = true)]
        q0: f64,
        #[arg(allow_negative_numbers = true)]
        q1: f64,
        #[arg(allow_negative_numbers = true)]
        q2: f64,
        #[arg(allow_negative_numbers = true)]
        q3: f64,
        #[arg(long)]
        json: bool,
    },
    /// The inverse Jacobian J_m (4×3, q̇ = J_m ẋ) at a plate position.
    Jacobian(Point),
}

impl KinArgs {
    /// `--json` was given.
    pub fn json(&self) -> bool {
        match self.cmd {
            KinCmd::Ik(Point { json, .. }) | KinCmd::Jacobian(Point { json, .. }) => json,
            KinCmd::Fk { json, .. } => json,
        }
    }
}

pub fn main(a: KinArgs) -> anyhow::Result<()> {
    let robot = r4_config::ConfigSource::open(a.config.config_dir)
        .and_then(|s| s.robot())?
        .robot();
    match a.cmd {
        KinCmd::Ik(Point { x, y, z, json }) => {
            let q = robot.ik(&Vector3::new(x, y, z))?;
            if json {
                println!("{}", serde_json::json!({ "q": [q[0], q[1], q[2], q[3]] }));
            } else {
                println!(
                    "q = [{:.9}, {:.9}, {:.9}, {:.9}] rad",
                    q[0], q[1], q[2], q[3]
                );
            }
        }
        KinCmd::Fk {
            q0,
            q1,
            q2,
            q3,
            json,
        } => {
            let q = Vector4::new(q0, q1, q2, q3);
            // Start from the workspace centre, below the elbows: the working branch.
            let x = robot.fk(&q, &Vector3::new(0.0, 0.0, -0.55))?;
            if json {
                println!("{}", serde_json::json!({ "x": [x[0], x[1], x[2]] }));
            } else {
                println!("x = [{:.12}, {:.12}, {:.12}] m", x[0], x[1], x[2]);
            }
        }
        KinCmd::Jacobian(Point { x, y, z, json }) => {
            let p = Vector3::new(x, y, z);
            let q = robot.ik(&p)?;
            let jm = robot.jm(&q, &p)?;
            let rows: Vec<[f64; 3]> = (0..4)
                .map(|i| [jm[(i, 0)], jm[(i, 1)], jm[(i, 2)]])
                .collect();
            if json {
                println!("{}", serde_json::json!({ "jm": rows }));
            } else {
                for r in rows {
                    println!("[{:>12.6} {:>12.6} {:>12.6}]", r[0], r[1], r[2]);
                }
            }
        }
    }
    Ok(())
}
