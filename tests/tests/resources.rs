//! No iceoryx2 resources of a stack are left behind: not after `r4 run`, not after a daemon is
//! killed with SIGKILL and the stack restarted.

use std::time::Duration;

use r4_system_tests::*;

#[test]
fn the_resource_check_sees_a_running_stack() {
    // The check below must be able to fail: while a stack runs, it finds its nodes and services.
    let ns = unique_namespace("seen");
    let _c = Daemon::start("r4-controller", &ns, &["--name", "adaptive"]);
    let found = eventually(Duration::from_secs(10), || {
        let r = namespace_resources(&ns);
        r.iter().any(|x| x.starts_with("service")).then_some(r)
    })
    .expect("a running controller's node and services are visible");
    assert!(
        found.iter().any(|x| x.contains("controller/adaptive")),
        "{found:?}"
    );
}

#[test]
fn sigkill_and_restart_leave_no_stale_resources() {
    let ns = unique_namespace("kill");
    let ctl = Daemon::start("r4-controller", &ns, &["--name", "adaptive"]);
    let tg = Daemon::start("r4-trajgen", &ns, &["--cycles", "0"]);
    let drv = Daemon::start(
        "r4-driver",
        &ns,
        &["--mode", "realtime", "--no-rt", "--activate", "adaptive"],
    );
    eventually(Duration::from_secs(20), || {
        status(&ns).filter(|s| s["driver"]["tick"].as_u64() > Some(2000))
    })
    .expect("stack runs");
    // Kill everything without a chance to clean up.
    ctl.kill9();
    tg.kill9();
    drv.kill9();
    assert!(
        !namespace_resources(&ns).is_empty(),
        "a killed stack leaves its nodes behind until the next start"
    );
    // Restart the stack: the new processes remove what the dead left.
    let ctl = Daemon::start("r4-controller", &ns, &["--name", "adaptive"]);
    let tg = Daemon::start("r4-trajgen", &ns, &["--cycles", "0"]);
    let drv = Daemon::start(
        "r4-driver",
        &ns,
        &["--mode", "realtime", "--no-rt", "--activate", "adaptive"],
    );
    eventually(Duration::from_secs(20), || {
        status(&ns).filter(|s| s["driver"]["tick"].as_u64() > Some(2000))
    })
    .expect("restarted stack runs");
    let left = namespace_resources(&ns);
    assert!(
        !left.iter().any(|r| r.contains("(dead)")),
        "dead nodes survived the restart: {left:?}"
    );
    assert!(
        drv.stop() && tg.stop() && ctl.stop(),
        "daemons exit 0 on SIGTERM"
    );
    let left = eventually(Duration::from_secs(5), || {
        let l = namespace_resources(&ns);
        l.is_empty().then_some(())
    });
    assert!(
        left.is_some(),
        "resources left after a clean stop: {:?}",
        namespace_resources(&ns)
    );
}
