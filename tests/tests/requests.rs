//! Requests to the driver against stopped processes and bad input (issue 27): a request its
//! client gave up on is never carried out later, and the surfaces that carry requests
//! (`r4 swap`, Foxglove's `/r4/swap`) refuse what they cannot do, saying why.
//!
//! The real-time tests share two cores with everything else on this machine: they run one at a
//! time (a lock) and assert behaviour, never a latency.

use std::process::{Command, Output, Stdio};
use std::time::Duration;

use r4_system_tests::*;

fn r4_in(ns: &str, args: &[&str]) -> Output {
    Command::new(bin("r4"))
        .args(args)
        .args(["--namespace", ns])
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

fn signal(pid: i32, sig: libc::c_int) {
    // SAFETY: kill(2) on our own child's pid, with a valid signal number.
    assert_eq!(unsafe { libc::kill(pid, sig) }, 0, "kill({pid}, {sig})");
}

/// Driver (real time), generator (forever), `adaptive` active and `feedforward` in standby.
fn realtime_stack(ns: &str) -> Vec<Daemon> {
    let d = vec![
        Daemon::start("r4-controller", ns, &["--name", "adaptive"]),
        Daemon::start("r4-controller", ns, &["--name", "feedforward"]),
        Daemon::start("r4-trajgen", ns, &["--cycles", "0"]),
        Daemon::start(
            "r4-driver",
            ns,
            &["--mode", "realtime", "--activate", "adaptive"],
        ),
    ];
    eventually(READY_TIMEOUT, || {
        status(ns).filter(|s| {
            s["driver"]["active_controller"] == "adaptive" && controller(s, "feedforward").is_some()
        })
    })
    .unwrap_or_else(|| panic!("the stack never came up: {:?}", status(ns)));
    d
}

fn swapped_to(s: &serde_json::Value, name: &str) -> bool {
    s["driver"]["last_swap"]["to"] == name
        || s["driver"]["swaps"]
            .as_array()
            .is_some_and(|w| w.iter().any(|r| r["to"] == name))
}

/// Issue 27, defect 1: SIGSTOP the driver, ask for a swap over a connection that stays open
/// (as Foxglove's `/r4/swap` and the bridge's relay keep theirs), the client times out, SIGCONT:
/// the swap, still queued in the stopped driver, must not happen afterwards.
#[test]
fn a_swap_reported_as_failed_is_never_carried_out_later() {
    let _l = one_at_a_time();
    let ns = unique_namespace("req-late");
    let stack = realtime_stack(&ns);
    let driver = stack.last().unwrap().pid();
    let bus = r4_bus::Bus::open(&ns, "test-client").unwrap();
    let mut client = bus.control_client().unwrap();
    let swap = r4_bus::Request::Swap {
        name: r4_bus::Name::new("feedforward").unwrap(),
        blend_ticks: r4_bus::Request::DEFAULT_BLEND,
        force: true,
    };
    signal(driver, libc::SIGSTOP);
    let asked = client.request(swap, Duration::from_millis(500));
    signal(driver, libc::SIGCONT);
    let err = asked.expect_err("a stopped driver answered");
    assert!(err.to_string().contains("did not answer"), "{err}");
    // The control thread takes requests in order: once a status is answered on the same
    // connection after SIGCONT, the queued swap has been answered (expired) too.
    let s = eventually(Duration::from_secs(20), || {
        client
            .request(r4_bus::Request::Status, Duration::from_secs(2))
            .ok()
    })
    .expect("the driver never answered after SIGCONT");
    assert_ne!(
        s.status.last_swap_to.as_str(),
        "feedforward",
        "the failed swap happened: {:?}",
        status(&ns)
    );
    let after = status(&ns).expect("status");
    assert!(
        !swapped_to(&after, "feedforward"),
        "the failed swap happened: {after}"
    );
    // and a swap asked now, by a client that waits, is carried out
    let again = eventually(Duration::from_secs(20), || {
        let o = r4_in(&ns, &["swap", "feedforward", "--force"]);
        o.status.success().then_some(o)
    });
    assert!(again.is_some(), "no swap after SIGCONT: {:?}", status(&ns));
}
