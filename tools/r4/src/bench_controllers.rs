//! `r4 bench`, the controllers section: users' own controllers beside the built-in adaptive
//! law, in the same run and the same stack — the Rust example of r4-client (`r4-example-pd`,
//! built with the system tests) and the Python example (`python-pd`, the `r4_client`
//! package). Lockstep ticks per second, then a real-time run each: state→command latency
//! p50/p99 and missed deadlines.

use std::path::Path;

use serde_json::{Value, json};

use crate::bench::{run_json, stats};

/// The instances measured and what each needs.
const INSTANCES: [&str; 3] = ["adaptive", "rust-pd", "python-pd"];

pub fn measure(dir: &Path, quick: bool, runs: usize) -> anyhow::Result<Value> {
    let cfg = ConfigFolder::write(dir)?;
    let mut out = serde_json::Map::new();
    for name in INSTANCES {
        let v = match cfg.missing(name) {
            Some(why) => json!({"skipped": why}),
            None => instance(dir, &cfg, name, quick, runs)
                .unwrap_or_else(|e| json!({"error": crate::sentence(&e)})),
        };
        out.insert(name.into(), v);
    }
    Ok(Value::Object(out))
}

fn instance(
    dir: &Path,
    cfg: &ConfigFolder,
    name: &str,
    quick: bool,
    runs: usize,
) -> anyhow::Result<Value> {
    let cfg_dir = cfg.path.display().to_string();
    let cycles = if quick { "1" } else { "4" };
    // `r4 run` of this instance in namespace `ns` and `mode`.
    let run = |ns: &str, mode: &str| {
        let a = [
            "run",
            "--json",
            "--mode",
            mode,
            "--namespace",
            ns,
            "--config-dir",
            &cfg_dir,
            "--controller",
            name,
            "--cycles",
            cycles,
        ];
        run_json(&dir.join("r4"), &a)
    };
    let mut rates = Vec::new();
    for i in 0..runs {
        let v = run(&format!("benchctl{}-{i}", std::process::id()), "lockstep")?;
        rates.push(v["steady_ticks_per_s"].as_f64().unwrap_or(f64::NAN));
    }
    let rt = run(&format!("benchctlrt{}", std::process::id()), "realtime")?;
    let (ticks, missed) = (rt["ticks"].as_f64(), rt["missed_ticks"].as_f64());
    Ok(json!({
        "lockstep_ticks_per_s": stats(&rates),
        "realtime": {
            "ticks": rt["ticks"],
            "missed_ticks": rt["missed_ticks"],
            "overruns": rt["overruns"],
            "missed_fraction": ticks.zip(missed).map(|(t, m)| m / t),
            "latency_ns": rt["latency_ns"],
        },
    }))
}

/// The built-in configuration written to a temporary folder, plus `rust-pd`: the Rust example
/// as an external instance with the gains of the shipped `python-pd`.
struct ConfigFolder {
    path: std::path::PathBuf,
    rust_example: std::path::PathBuf,
}

impl ConfigFolder {
    fn write(dir: &Path) -> anyhow::Result<ConfigFolder> {
        let path =
            std::env::temp_dir().join(format!("r4-bench-controllers-{}", std::process::id()));
        let e = |e: std::io::Error| anyhow::Error::new(e).context(path.display().to_string());
        for (rel, body) in r4_config::embedded_files() {
            let p = path.join(rel);
            std::fs::create_dir_all(p.parent().unwrap_or(&path)).map_err(e)?;
            std::fs::write(&p, body).map_err(e)?;
        }
        let rust_example = dir.join("r4-example-pd");
        let python = std::fs::read_to_string(path.join("controllers/python-pd.toml")).map_err(e)?;
        let params = python.find("[params]").map_or("", |i| &python[i..]);
        let body = format!(
            "law = \"external\"\ncommand = [{:?}]\n{params}",
            rust_example.display().to_string()
        );
        std::fs::write(path.join("controllers/rust-pd.toml"), body).map_err(e)?;
        Ok(ConfigFolder { path, rust_example })
    }

    /// Why an instance cannot be measured here, if it cannot.
    fn missing(&self, name: &str) -> Option<String> {
        match name {
            "rust-pd" if !self.rust_example.exists() => Some(format!(
                "{} is not built: cargo build --release -p r4-system-tests",
                self.rust_example.display()
            )),
            "python-pd" => {
                let ok = std::process::Command::new("python3")
                    .args(["-c", "import r4_client.examples.pd"])
                    .output()
                    .is_ok_and(|o| o.status.success());
                (!ok).then(|| "python3 cannot import r4_client: pip install ./python".to_string())
            }
            _ => None,
        }
    }
}

impl Drop for ConfigFolder {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

/// The section as table lines.
pub fn print(v: &Value) {
    println!(
        "controllers (lockstep ticks/s median; real time: missed of ticks, state→command p50/p99 µs):"
    );
    for name in INSTANCES {
        let c = &v[name];
        if c.get("lockstep_ticks_per_s").is_none() {
            println!("  {name:<10} {c}");
            continue;
        }
        let us = |k: &str| {
            c["realtime"]["latency_ns"][k]
                .as_f64()
                .map_or("-".into(), |x| format!("{:.1}", x / 1e3))
        };
        println!(
            "  {name:<10} {:>8.0} ticks/s   missed {} of {}   p50 {} µs  p99 {} µs",
            c["lockstep_ticks_per_s"]["median"]
                .as_f64()
                .unwrap_or(f64::NAN),
            c["realtime"]["missed_ticks"],
            c["realtime"]["ticks"],
            us("p50"),
            us("p99"),
        );
    }
}
