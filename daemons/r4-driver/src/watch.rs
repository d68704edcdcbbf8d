//! Dead-controller detection off the control thread: every 20 ms, list the namespace's
//! controller nodes; a node that died, or that was alive and has vanished (another process's
//! start-up may already have removed a dead node's files), is reported once over a channel
//! that the control loop drains with `try_recv` between ticks.

use std::collections::HashMap;
use std::sync::mpsc;
use std::time::Duration;

use r4_bus::{Bus, Name};

const PERIOD: Duration = Duration::from_millis(20);
const PREFIX: &str = "controller/";

pub fn spawn(namespace: String) -> Result<mpsc::Receiver<Name>, String> {
    let (tx, rx) = mpsc::channel();
    // The thread opens its own node: iceoryx2 ports and nodes stay on the thread that made them.
    let bus = std::thread::Builder::new().name("r4-driver-watch".into());
    bus.spawn(move || {
        let bus = match Bus::open(&namespace, "driver-watch") {
            Ok(b) => b,
            Err(e) => {
                tracing::warn!("dead-controller detection is off: {e}");
                return;
            }
        };
        // node id → (controller name, pid), for the nodes seen alive
        let mut alive: HashMap<u128, (Name, i32)> = HashMap::new();
        loop {
            std::thread::sleep(PERIOD);
            let Ok(nodes) = bus.nodes_with_prefix(PREFIX) else {
                continue;
            };
            if nodes.iter().any(|n| !n.alive) {
                // Free what the dead left behind now, not at the next process start.
                let _ = bus.cleanup_dead_nodes();
            }
            let mut seen = HashMap::new();
            let mut listed_dead = Vec::new();
            for n in &nodes {
                let Some(name) = n.role.strip_prefix(PREFIX).and_then(Name::new) else {
                    continue;
                };
                if n.alive {
                    seen.insert(n.id, (name, n.pid));
                } else {
                    listed_dead.push(n.id);
                }
            }
            for (id, (name, pid)) in alive.iter() {
                if seen.contains_key(id) {
                    continue;
                }
                if listed_dead.contains(id) {
                    // iceoryx2 itself found the node dead (its owner lock is gone).
                    if tx.send(*name).is_err() {
                        return;
                    }
                    continue;
                }
                // A node can be missing from one listing while its files are being read or
                // written; only a process that no longer exists has died.
                if process_exists(*pid) {
                    seen.insert(*id, (*name, *pid));
                } else if tx.send(*name).is_err() {
                    return;
                }
            }
            alive = seen;
        }
    })
    .map_err(|e| format!("cannot start the dead-controller watch: {e}"))?;
    Ok(rx)
}

/// Does process `pid` exist? (kill with signal 0 checks without sending anything.)
fn process_exists(pid: i32) -> bool {
    // SAFETY: signal 0 only checks for existence and permission.
    let rc = unsafe { libc::kill(pid, 0) };
    rc == 0 || std::io::Error::last_os_error().raw_os_error() != Some(libc::ESRCH)
}
