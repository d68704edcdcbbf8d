//! Opening a Zenoh session the way every r4 program does: Zenoh's own configuration (a file
//! the user gives, for TLS, authentication or access control), then the endpoints given on
//! the command line, then r4's defaults for what the file does not say.

use std::path::PathBuf;

use zenoh::Wait;

use crate::{Cell, RemoteError};

/// Zenoh options shared by the bridge and every remote client.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct ZenohArgs {
    /// Connect to this Zenoh endpoint (e.g. `tcp/10.0.0.5:7447`); repeatable. Without one,
    /// Zenoh's own discovery finds the peers (multicast scouting).
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Listen on this Zenoh endpoint (e.g. `tcp/0.0.0.0:7447`); repeatable.
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// A Zenoh configuration file (JSON5, Zenoh's own format: TLS, user/password, access
    /// control, ...). `--connect` and `--listen` add to it. Without a file r4 shortens Zenoh's
    /// link lease to 1 s, so a dropped link is noticed in about a second, not ten.
    #[arg(long, value_name = "FILE", env = "R4_ZENOH_CONFIG")]
    pub zenoh_config: Option<PathBuf>,
}

/// `--remote CELL` and how to reach it: what `r4 status`, `r4 monitor`, `r4 swap`,
/// `r4 param` and `r4-logger` take to work on a cell over Zenoh instead of the local bus.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct RemoteArgs {
    /// Work on this cell over Zenoh (its r4-bridge) instead of the local stack.
    #[arg(long, value_name = "CELL")]
    pub remote: Option<Cell>,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// Link lease without a configuration file, ms (Zenoh's default is 10 000).
pub const LEASE_MS: u64 = 1000;

fn insert(c: &mut zenoh::Config, key: &str, value: &str) -> Result<(), RemoteError> {
    c.insert_json5(key, value)
        .map_err(|e| RemoteError::Config(format!("{key} = {value}: {}", plain(&e.to_string()))))
}

/// A Zenoh error without the source location it appends (" at /path/to/zenoh/src/…").
pub fn plain(e: &str) -> &str {
    e.split(" at /").next().unwrap_or(e).trim_end_matches('.')
}

fn json_list(items: &[String]) -> String {
    serde_json::Value::from(items.to_vec()).to_string()
}

impl ZenohArgs {
    /// The configuration file's text, or `None`.
    pub fn file(&self) -> Result<Option<zenoh::Config>, RemoteError> {
        let Some(path) = &self.zenoh_config else {
            return Ok(None);
        };
        let refuse = |why: String| RemoteError::ConfigFile {
            path: path.display().to_string(),
            why,
        };
        // The one bounded reader of configuration files: a regular file of at most 1 MiB,
        // never a device or FIFO (which Zenoh's own reader would read without bound).
        let text = r4_config::read_config_file(path).map_err(|e| refuse(e.message))?;
        let json = path
            .extension()
            .is_some_and(|x| x == "json" || x == "json5");
        let parsed = if json {
            zenoh::Config::from_json5(&text)
        } else {
            // YAML: Zenoh parses it from the file, checked just above.
            zenoh::Config::from_file(path)
        };
        parsed.map(Some).map_err(|e| refuse(e.to_string()))
    }

    /// The session's configuration: the file (or Zenoh's defaults), in peer mode, with the
    /// endpoints of the command line.
    pub fn config(&self) -> Result<zenoh::Config, RemoteError> {
        let file = self.file()?;
        let from_file = file.is_some();
        let mut c = file.unwrap_or_default();
        if !from_file {
            insert(&mut c, "mode", "\"peer\"")?;
            insert(&mut c, "transport/link/tx/lease", &LEASE_MS.to_string())?;
            // Reconnect promptly once a dropped link is back (Zenoh: 1 s, doubling to 4 s).
            // A congested link: wait up to 50 ms for room, then drop (the bridge must keep
            // draining the bus; the remote side counts what never came). Zenoh waits 1 ms,
            // which a lockstep burst on a healthy link can exceed.
            insert(
                &mut c,
                "transport/link/tx/queue/congestion_control/drop/wait_before_drop",
                "50000",
            )?;
            insert(&mut c, "transport/link/tx/queue/size/data", "16")?;
            insert(
                &mut c,
                "connect/retry",
                "{ period_init_ms: 200, period_max_ms: 1000, period_increase_factor: 2 }",
            )?;
        }
        if !self.connect.is_empty() {
            insert(&mut c, "connect/endpoints", &json_list(&self.connect))?;
            if !from_file {
                // Told where to go: no multicast discovery of whatever else is on the LAN.
                insert(&mut c, "scouting/multicast/enabled", "false")?;
            }
        }
        if !self.listen.is_empty() {
            insert(&mut c, "listen/endpoints", &json_list(&self.listen))?;
        }
        Ok(c)
    }

    /// Whether the configuration file turns Zenoh's access control on.
    pub fn file_has_access_control(&self) -> Result<bool, RemoteError> {
        Ok(self
            .file()?
            .and_then(|c| c.get_json("access_control/enabled").ok())
            .is_some_and(|v| v.trim() == "true"))
    }
}

/// Opens a session.
pub fn open(config: zenoh::Config) -> Result<zenoh::Session, RemoteError> {
    zenoh::open(config)
        .wait()
        .map_err(|e| RemoteError::zenoh("opening a session", e))
}

/// Opens a client's session for `args`.
pub fn open_client(args: &ZenohArgs) -> Result<zenoh::Session, RemoteError> {
    open(args.config()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_and_defaults_go_into_the_configuration() {
        let a = ZenohArgs {
            connect: vec!["tcp/10.0.0.5:7447".into()],
            listen: vec!["tcp/0.0.0.0:7447".into()],
            zenoh_config: None,
        };
        let c = a.config().unwrap();
        assert!(
            c.get_json("connect/endpoints")
                .unwrap()
                .contains("tcp/10.0.0.5:7447")
        );
        assert!(
            c.get_json("listen/endpoints")
                .unwrap()
                .contains("tcp/0.0.0.0:7447")
        );
        assert_eq!(c.get_json("transport/link/tx/lease").unwrap(), "1000");
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        let bad = ZenohArgs {
            connect: vec!["not an endpoint".into()],
            ..ZenohArgs::default()
        };
        let e = bad.config().unwrap_err().to_string();
        assert!(e.contains("connect/endpoints"), "{e}");
    }

    #[test]
    fn a_missing_or_malformed_file_is_named() {
        let dir = std::env::temp_dir().join(format!("r4-remote-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bad = dir.join("bad.json5");
        std::fs::write(&bad, "{ mode: ").unwrap();
        for p in [dir.join("none.json5"), bad.clone()] {
            let a = ZenohArgs {
                zenoh_config: Some(p.clone()),
                ..ZenohArgs::default()
            };
            let e = a.config().unwrap_err().to_string();
            assert!(e.contains(&p.display().to_string()), "{e}");
        }
        let acl = dir.join("acl.json5");
        std::fs::write(
            &acl,
            "{ access_control: { enabled: true, default_permission: 'deny' } }",
        )
        .unwrap();
        let a = ZenohArgs {
            zenoh_config: Some(acl),
            ..ZenohArgs::default()
        };
        assert!(a.file_has_access_control().unwrap());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
