//! A process killed with SIGKILL leaves files under /dev/shm and /tmp/iceoryx2; the next
//! `Bus::open` removes them all.
//!
//! What iceoryx2 0.10 creates for a node with id N and ports P1..Pk (default config):
//! - /tmp/iceoryx2/nodes/iox2_N.node_monitor{,_context,_owner_lock} and the directory
//!   /tmp/iceoryx2/nodes/N/ with iox2_node.details, iox2_P.port_tag per port and
//!   iox2_<service hash>.service_tag per service;
//! - /dev/shm/iox2_<hash>_P.data: a publisher's data segment;
//!   /dev/shm/iox2_<hash>_P_Q.connection: a publisher P to subscriber Q queue;
//!   /tmp/iceoryx2/iox2_P.event: a listener's socket, /dev/shm/iox2_<hash>_P.event_mgmt;
//! - per service (removed with its last node): /tmp/iceoryx2/services/iox2_<hash>.service and
//!   /dev/shm/iox2_<hash>_<service id>.dynamic.
//!
//! The child is this test binary run again with `R4_BUS_DEAD_NODE_CHILD` set.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};

use iceoryx2::prelude::*;
use r4_bus::{Bus, Event, State};

const CHILD_ENV: &str = "R4_BUS_DEAD_NODE_CHILD";

/// Runs only as the child: opens ports, reports its node id, then waits to be killed.
#[test]
fn child_entry() {
    let Ok(ns) = std::env::var(CHILD_ENV) else {
        return;
    };
    // never outlive the test that started us, even if it panics
    // SAFETY: prctl with PR_SET_PDEATHSIG takes a signal number, nothing else.
    unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) };
    let bus = Bus::open(&ns, "controller/doomed").unwrap();
    let mut publisher = bus.publisher::<State>().unwrap();
    let _subscriber = bus.subscriber::<State>(16).unwrap();
    let notifier = bus.notifier(Event::STATE_READY).unwrap();
    let _listener = bus.listener(Event::STATE_READY).unwrap();
    publisher.send(&State::default()).unwrap();
    notifier.notify().unwrap();
    println!("NODE_ID {}", bus.node_id());
    loop {
        std::thread::park();
    }
}

/// Every path under `dir` (recursively) whose file name contains one of `ids`.
fn files_naming(dir: &Path, ids: &[String]) -> Vec<String> {
    let mut found = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return found;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        if ids.iter().any(|id| name.contains(id.as_str())) {
            found.push(path.display().to_string());
        }
        if path.is_dir() {
            found.extend(files_naming(&path, ids));
        }
    }
    found
}

#[test]
fn a_killed_process_leaves_nothing_behind_after_the_next_open() {
    if std::env::var(CHILD_ENV).is_ok() {
        return;
    }
    let ns = format!("dead-{}", std::process::id());
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "child_entry", "--nocapture", "--test-threads=1"])
        .env(CHILD_ENV, &ns)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = BufReader::new(child.stdout.take().unwrap());
    let node_id = stdout
        .lines()
        .map_while(Result::ok)
        // libtest prints "test child_entry ... " before the child's own line
        .find_map(|l| {
            l.split_once("NODE_ID ")
                .map(|(_, id)| id.trim().to_string())
        })
        .expect("the child did not report its node id");

    // What the child owns: its node id and the ids of its ports (named by its port tags).
    let node_dir = Path::new("/tmp/iceoryx2/nodes").join(&node_id);
    let mut ids = vec![node_id.clone()];
    for entry in std::fs::read_dir(&node_dir).unwrap().flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if let Some(port) = name
            .strip_prefix("iox2_")
            .and_then(|n| n.strip_suffix(".port_tag"))
        {
            ids.push(port.to_string());
        }
    }
    assert_eq!(
        ids.len(),
        1 + 4,
        "expected four port tags in {}",
        node_dir.display()
    );
    let shm_before = files_naming(Path::new("/dev/shm"), &ids);
    assert!(
        shm_before.iter().any(|f| f.ends_with(".data")),
        "no data segment found: {shm_before:?}"
    );
    assert!(
        shm_before.iter().any(|f| f.ends_with(".connection")),
        "no connection found: {shm_before:?}"
    );
    assert!(!files_naming(Path::new("/tmp/iceoryx2"), &ids).is_empty());

    let observer = Bus::open(&ns, "driver").unwrap();
    assert!(observer.is_alive("controller/doomed").unwrap());

    child.kill().unwrap(); // SIGKILL: no destructor runs
    child.wait().unwrap();
    // dead, or already cleaned up by a parallel Bus::open: never alive
    assert!(!observer.is_alive("controller/doomed").unwrap());

    let restarted = Bus::open(&ns, "controller/doomed").unwrap();
    assert!(
        restarted.nodes().unwrap().iter().all(|n| n.alive),
        "a dead node is still listed"
    );
    assert_eq!(
        files_naming(Path::new("/dev/shm"), &ids),
        Vec::<String>::new()
    );
    assert_eq!(
        files_naming(Path::new("/tmp/iceoryx2"), &ids),
        Vec::<String>::new()
    );
    // its services had no other user: they are gone too
    for suffix in ["state", "state_ready"] {
        let name = ServiceName::new(&format!("{ns}/{suffix}")).unwrap();
        let pattern = if suffix == "state" {
            MessagingPattern::PublishSubscribe
        } else {
            MessagingPattern::Event
        };
        let exists = ipc::Service::does_exist(&name, Config::global_config(), pattern).unwrap();
        assert!(!exists, "service {ns}/{suffix} survived its only user");
    }
    // and the restarted process can take the publisher slot again
    drop(observer);
    assert!(restarted.publisher::<State>().is_ok());
}
