//! The control interface over request-response.

mod common;

use std::sync::mpsc;
use std::time::Duration;

use common::unique_ns;
use r4_bus::{Bus, BusError, ControlResponse, DriverStatus, Name, Request, refusal, request_kind};

/// Runs a fake driver answering `n` requests in its own thread; returns once it serves.
fn fake_driver(ns: &str, n: usize) -> std::thread::JoinHandle<Vec<Request>> {
    let (ready_tx, ready_rx) = mpsc::channel();
    let ns = ns.to_string();
    let handle = std::thread::spawn(move || {
        let bus = Bus::open(&ns, "driver").unwrap();
        let mut server = bus.control_server().unwrap();
        ready_tx.send(()).unwrap();
        let mut seen = Vec::new();
        let status = DriverStatus {
            tick: 1234,
            active: Name::new("feedforward").unwrap(),
            ..Default::default()
        };
        while seen.len() < n {
            server
                .poll(|req, _deadline| {
                    seen.push(req);
                    match req {
                        Request::Swap { name, .. } if name.as_str() == "adaptive" => {
                            let mut r = ControlResponse::accepted(
                                request_kind::SWAP,
                                &status,
                                "adaptive active from tick 1300",
                            );
                            r.switch_tick = 1300;
                            r.torque_step = [0.1, -0.2, 0.05, 0.0];
                            r.torque_step_max_abs = 0.2;
                            r
                        }
                        Request::Swap { .. } => ControlResponse::refused(
                            request_kind::SWAP,
                            refusal::UNKNOWN_CONTROLLER,
                            &status,
                            "no controller of that name is connected",
                        ),
                        Request::Status => {
                            ControlResponse::accepted(request_kind::STATUS, &status, "")
                        }
                        _ => ControlResponse::refused(0, refusal::UNSUPPORTED, &status, "not here"),
                    }
                })
                .unwrap();
            std::thread::sleep(Duration::from_micros(100));
        }
        seen
    });
    ready_rx.recv().unwrap();
    handle
}

#[test]
fn requests_reach_the_driver_and_its_answers_come_back() {
    let ns = unique_ns("ctl");
    let driver = fake_driver(&ns, 3);
    let bus = Bus::open(&ns, "r4-tool").unwrap();
    let mut client = bus.control_client().unwrap();
    let wait = Duration::from_secs(30); // bounds a broken test; no timing is asserted

    let status = client.request(Request::Status, wait).unwrap();
    assert!(status.is_ok());
    assert_eq!(status.status.tick, 1234);
    assert_eq!(status.status.active.as_str(), "feedforward");

    let adaptive = Name::new("adaptive").unwrap();
    let swap = client
        .request(
            Request::Swap {
                name: adaptive,
                blend_ticks: Request::DEFAULT_BLEND,
                force: false,
            },
            wait,
        )
        .unwrap();
    assert!(swap.is_ok());
    assert_eq!(
        (swap.kind, swap.switch_tick, swap.torque_step_max_abs),
        (request_kind::SWAP, 1300, 0.2)
    );
    assert_eq!(swap.torque_step, [0.1, -0.2, 0.05, 0.0]);
    assert_eq!(swap.message(), "adaptive active from tick 1300");

    let unknown = Name::new("nobody").unwrap();
    let refused = client
        .request(
            Request::Swap {
                name: unknown,
                blend_ticks: 10,
                force: true,
            },
            wait,
        )
        .unwrap();
    assert!(!refused.is_ok());
    assert_eq!(refused.refusal, refusal::UNKNOWN_CONTROLLER);

    let seen = driver.join().unwrap();
    assert_eq!(
        seen[1],
        Request::Swap {
            name: adaptive,
            blend_ticks: u64::MAX,
            force: false,
        }
    );
}

#[test]
fn a_request_without_a_driver_fails_at_once_with_a_sentence() {
    let ns = unique_ns("nodrv");
    let bus = Bus::open(&ns, "r4-tool").unwrap();
    let mut client = bus.control_client().unwrap();
    let err = client
        .request(Request::Status, Duration::from_secs(30))
        .err()
        .unwrap();
    assert!(matches!(err, BusError::NoDriver { .. }));
    assert_eq!(
        err.to_string(),
        format!("no driver serves {ns}/control: is the driver running in namespace {ns}?")
    );
}

#[test]
fn a_driver_that_does_not_answer_times_out() {
    let ns = unique_ns("mute");
    let driver = Bus::open(&ns, "driver").unwrap();
    let _server = driver.control_server().unwrap(); // never polled
    let tool = Bus::open(&ns, "r4-tool").unwrap();
    let mut client = tool.control_client().unwrap();
    let err = client
        .request(Request::Hold, Duration::from_millis(20))
        .err()
        .unwrap();
    assert_eq!(
        err.to_string(),
        format!("the driver serving {ns}/control did not answer within 20 ms")
    );
}

/// Issue 27, defect 1: a request its client gave up on is never carried out. The server
/// (a driver stopped by SIGSTOP, say) takes it only after the client timed out: it is refused
/// as expired without reaching the handler.
#[test]
fn a_request_taken_after_its_client_gave_up_is_refused_as_expired() {
    let ns = unique_ns("late");
    let driver = Bus::open(&ns, "driver").unwrap();
    let mut server = driver.control_server().unwrap();
    let tool = Bus::open(&ns, "r4-tool").unwrap();
    let mut client = tool.control_client().unwrap();
    assert!(
        client
            .request(Request::Hold, Duration::from_millis(20))
            .is_err()
    );
    let mut handled = 0;
    let answered = server
        .poll(|_, _| {
            handled += 1;
            ControlResponse::accepted(request_kind::HOLD, &DriverStatus::default(), "holding")
        })
        .unwrap();
    assert_eq!(
        (answered, handled),
        (1, 0),
        "the late request reached the handler"
    );
}

#[test]
fn only_one_driver_serves_a_namespace() {
    let ns = unique_ns("srv2");
    let a = Bus::open(&ns, "driver").unwrap();
    let b = Bus::open(&ns, "driver").unwrap();
    let _first = a.control_server().unwrap();
    assert!(matches!(
        b.control_server(),
        Err(BusError::TooManyPorts { .. })
    ));
}
