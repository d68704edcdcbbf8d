//! Dead-controller detection off the control thread: every 20 ms, list the namespace's
//! controller nodes; the node that holds a controller's name and died, or that was alive and
//! has vanished (another process's start-up may already have removed a dead node's files), is
//! reported once over a channel that the control loop drains with `try_recv` between ticks.
//!
//! Only the process that holds the name counts: a second process started with the same name
//! opens a node, is refused its role (r4_bus::Bus::claim_role) and exits; its node coming and
//! going is not the controller's death.

use std::collections::HashMap;
use std::sync::mpsc;
use std::time::Duration;

use anyhow::Context;
use r4_bus::{Bus, Name};

const PERIOD: Duration = Duration::from_millis(20);
const PREFIX: &str = r4_bus::services::role::CONTROLLER_PREFIX;

pub fn spawn(namespace: String) -> anyhow::Result<mpsc::Receiver<Name>> {
    let (tx, rx) = mpsc::channel();
    // The thread opens its own node: iceoryx2 ports and nodes stay on the thread that made them.
    let bus = std::thread::Builder::new().name("r4-driver-watch".into());
    bus.spawn(move || {
        let bus = match Bus::open(&namespace, r4_bus::services::role::DRIVER_WATCH) {
            Ok(b) => b,
            Err(e) => {
                tracing::warn!("dead-controller detection is off: {e}");
                return;
            }
        };
        // controller name → (node id, pid) of the process that holds the name
        let mut owners: HashMap<Name, (u128, i32)> = HashMap::new();
        loop {
            std::thread::sleep(PERIOD);
            let Ok(nodes) = bus.nodes_with_prefix(PREFIX) else {
                continue;
            };
            if nodes.iter().any(|n| !n.alive) {
                // Free what the dead left behind now, not at the next process start.
                let _ = bus.cleanup_dead_nodes();
            }
            let listed: Vec<(Name, u128, i32, bool)> = nodes
                .iter()
                .filter_map(|n| {
                    let name = n.role.strip_prefix(PREFIX).and_then(Name::new)?;
                    Some((name, n.id, n.pid, n.alive))
                })
                .collect();
            for (name, died) in judge(&mut owners, &listed, r4_bus::ipc::process_exists) {
                if died && tx.send(name).is_err() {
                    return;
                }
            }
        }
    })
    .context("cannot start the dead-controller watch")?;
    Ok(rx)
}

/// One listing (`(name, node id, pid, alive)` per controller node) against the holders of the
/// names: returns `(name, true)` for each holder that died. The first live node seen with a
/// name holds it until it dies; a holder missing from a listing while its process exists is
/// kept (a listing can miss a node whose files are being written).
fn judge(
    owners: &mut HashMap<Name, (u128, i32)>,
    listed: &[(Name, u128, i32, bool)],
    exists: impl Fn(i32) -> bool,
) -> Vec<(Name, bool)> {
    let mut out = Vec::new();
    owners.retain(|name, (id, pid)| {
        let entry = listed.iter().find(|l| l.1 == *id);
        // iceoryx2 lists a node dead when its owner lock is not held, which a live process's
        // node can look like for a moment (as r4_bus's cleanup knows; iceoryx2 issue #1880
        // reports it while another node is being created, which is when CI saw it here): dead
        // means its process is gone too.
        let died = match entry {
            Some(&(_, _, _, alive)) => !alive && !exists(*pid),
            None => !exists(*pid),
        };
        if died {
            out.push((*name, true));
        }
        !died
    });
    for &(name, id, pid, alive) in listed {
        if alive && !owners.contains_key(&name) && !out.iter().any(|o| o.0 == name) {
            owners.insert(name, (id, pid));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 12, defect 6: a second `r4-controller --name adaptive` comes and goes; the driver
    /// must not take that for the death of the running adaptive.
    #[test]
    fn an_intruder_of_the_same_name_coming_and_going_is_not_a_death() {
        let a = Name::new("adaptive").unwrap();
        let mut owners = HashMap::new();
        let all = |_| true;
        assert!(judge(&mut owners, &[(a, 1, 100, true)], all).is_empty());
        assert!(judge(&mut owners, &[(a, 1, 100, true), (a, 2, 200, true)], all).is_empty());
        assert!(judge(&mut owners, &[(a, 1, 100, true)], all).is_empty());
        assert_eq!(owners[&a], (1, 100));
    }

    #[test]
    fn the_holders_death_is_told_once_and_a_restarted_process_takes_the_name() {
        let a = Name::new("adaptive").unwrap();
        let mut owners = HashMap::new();
        judge(&mut owners, &[(a, 1, 100, true)], |_| true);
        // killed and already replaced within one period: its node is gone, its pid too
        let died = judge(&mut owners, &[(a, 2, 200, true)], |pid| pid != 100);
        assert_eq!(died, vec![(a, true)]);
        assert!(judge(&mut owners, &[(a, 2, 200, true)], |pid| pid != 100).is_empty());
        assert_eq!(owners[&a], (2, 200));
        // listed dead by iceoryx2 while its process still runs: not dead (seen once in CI, as
        // a second `r4-controller --name adaptive` came and went); dead once the process is gone
        assert!(judge(&mut owners, &[(a, 2, 200, false)], |_| true).is_empty());
        assert_eq!(
            judge(&mut owners, &[(a, 2, 200, false)], |pid| pid != 200),
            vec![(a, true)]
        );
        // missing from one listing while the process exists: kept
        judge(&mut owners, &[(a, 3, 300, true)], |_| true);
        assert!(judge(&mut owners, &[], |_| true).is_empty());
        assert_eq!(owners[&a], (3, 300));
    }
}
