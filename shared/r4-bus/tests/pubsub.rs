//! Publish-subscribe, events and waiting within one process.

mod common;

use std::time::{Duration, Instant};

use common::unique_ns;
use r4_bus::services::Topic;
use r4_bus::{Bus, Event, Flow, Reference, State, Waited};

fn state(tick: u64) -> State {
    State {
        tick,
        t: tick as f64 * 1e-4,
        q: [tick as f64, 1.0, 2.0, 3.0],
        ..Default::default()
    }
}

#[test]
fn a_sample_sent_is_received_unchanged() {
    let bus = Bus::open(&unique_ns("rt"), "test").unwrap();
    let mut publisher = bus.publisher::<State>().unwrap();
    let mut subscriber = bus.subscriber::<State>(16).unwrap();
    assert_eq!(subscriber.receive().unwrap(), None);

    let sent = state(42);
    assert_eq!(publisher.send(&sent).unwrap(), 1);
    assert_eq!(subscriber.receive().unwrap(), Some(sent));
    assert_eq!(subscriber.receive().unwrap(), None);

    for k in 0..10 {
        publisher.send(&state(k)).unwrap();
    }
    let mut ticks = Vec::new();
    assert_eq!(subscriber.drain(|s| ticks.push(s.tick)).unwrap(), 10);
    assert_eq!(ticks, (0..10).collect::<Vec<_>>());
}

#[test]
fn namespaces_never_cross() {
    let a = Bus::open(&unique_ns("nsa"), "test").unwrap();
    let b = Bus::open(&unique_ns("nsb"), "test").unwrap();
    let mut pub_a = a.publisher::<State>().unwrap();
    let mut pub_b = b.publisher::<State>().unwrap(); // would be refused (max 1) if they crossed
    let mut sub_a = a.subscriber::<State>(16).unwrap();
    let mut sub_b = b.subscriber::<State>(16).unwrap();
    let listener_b = b.listener(Event::STATE_READY).unwrap();
    let notifier_a = a.notifier(Event::STATE_READY).unwrap();

    pub_a.send(&state(1)).unwrap();
    notifier_a.notify().unwrap();
    pub_b.send(&state(2)).unwrap();

    assert_eq!(sub_a.receive().unwrap().map(|s| s.tick), Some(1));
    assert_eq!(sub_a.receive().unwrap(), None);
    assert_eq!(sub_b.receive().unwrap().map(|s| s.tick), Some(2));
    assert_eq!(sub_b.receive().unwrap(), None);
    assert_eq!(
        listener_b.try_wait_all().unwrap(),
        0,
        "a's notification woke b"
    );

    // nodes are namespaced too
    let roles_a: Vec<_> = a.nodes().unwrap().into_iter().map(|n| n.role).collect();
    assert_eq!(roles_a, vec!["test".to_string()]);
}

#[test]
fn a_second_driver_in_a_namespace_is_refused() {
    let ns = unique_ns("two");
    let first = Bus::open(&ns, "driver").unwrap();
    let second = Bus::open(&ns, "driver").unwrap();
    let _p = first.publisher::<State>().unwrap();
    let err = match second.publisher::<State>() {
        Ok(_) => panic!("two publishers of State in one namespace"),
        Err(e) => e.to_string(),
    };
    assert_eq!(
        err,
        format!(
            "service {ns}/state already has the 1 publisher it allows: \
             is another instance of this process running in namespace {ns}?"
        )
    );
}

#[test]
fn a_slow_reader_loses_its_oldest_samples_and_never_blocks_the_publisher() {
    let bus = Bus::open(&unique_ns("slow"), "test").unwrap();
    let mut publisher = bus.publisher::<State>().unwrap();
    let mut slow = bus.subscriber::<State>(4).unwrap();
    for k in 0..100 {
        publisher.send(&state(k)).unwrap();
    }
    let mut ticks = Vec::new();
    slow.drain(|s| ticks.push(s.tick)).unwrap();
    assert_eq!(ticks, vec![96, 97, 98, 99]);
}

#[test]
fn too_deep_a_queue_is_refused_with_the_limit() {
    let ns = unique_ns("deep");
    let bus = Bus::open(&ns, "test").unwrap();
    let max = State::QOS.subscriber_max_buffer_size;
    let err = bus.subscriber::<State>(max + 1).err().unwrap().to_string();
    assert_eq!(
        err,
        format!(
            "a subscriber of {ns}/state asks for a queue of {} samples but the service allows at most {max}",
            max + 1
        )
    );
    assert!(bus.subscriber::<State>(max).is_ok());
}

#[test]
fn a_late_controller_receives_the_reference_window_already_published() {
    let bus = Bus::open(&unique_ns("hist"), "test").unwrap();
    let mut publisher = bus.publisher::<Reference>().unwrap();
    for k in 0..3000 {
        publisher
            .send(&Reference {
                tick: k,
                ..Default::default()
            })
            .unwrap();
    }
    let mut late = bus.subscriber::<Reference>(4096).unwrap();
    publisher.update_connections().unwrap(); // what the next send would do
    let mut ticks = Vec::new();
    late.drain(|r| ticks.push(r.tick)).unwrap();
    assert_eq!(ticks, (0..3000).collect::<Vec<_>>());
}

#[test]
fn a_waiter_finds_a_sample_whether_it_polls_or_only_blocks() {
    for poll in [Duration::ZERO, Duration::from_micros(50)] {
        let ns = unique_ns("wait");
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let ns2 = ns.clone();
        // How far the controller side got: the driver side never runs more than half a queue
        // ahead, as a real driver never does (the State queue holds 12.8 ms of ticks).
        let taken = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
        let taken2 = taken.clone();
        let ahead = State::QOS.subscriber_max_buffer_size as u64 / 2;
        // The driver side: publishes State(k) once the controller side has subscribed.
        let driver = std::thread::spawn(move || {
            let bus = Bus::open(&ns2, "driver").unwrap();
            let mut publisher = bus.publisher::<State>().unwrap();
            let notifier = bus.notifier(Event::STATE_READY).unwrap();
            ready_rx.recv().unwrap();
            for k in 0..2000 {
                while k >= taken2.load(std::sync::atomic::Ordering::Acquire) + ahead {
                    std::thread::yield_now();
                }
                publisher.send(&state(k)).unwrap();
                notifier.notify().unwrap();
                if k % 7 == 0 {
                    std::thread::yield_now();
                }
            }
        });
        let bus = Bus::open(&ns, "controller/test").unwrap();
        let mut waiter = bus
            .waiter::<State>(State::QOS.subscriber_max_buffer_size, poll)
            .unwrap();
        ready_tx.send(()).unwrap();
        let mut expected = 0;
        while expected < 2000 {
            // generous deadline: it bounds a broken test, the test asserts no timing
            let outcome = waiter
                .wait_until(Instant::now() + Duration::from_secs(30), |s| {
                    assert_eq!(s.tick, expected, "lost or reordered a sample");
                    expected += 1;
                    taken.store(expected, std::sync::atomic::Ordering::Release);
                    Flow::Done
                })
                .unwrap();
            assert_eq!(
                outcome,
                Waited::Done,
                "waited in vain for State({expected}) with poll {poll:?}"
            );
        }
        driver.join().unwrap();
        let stats = waiter.stats();
        assert_eq!(stats.immediate + stats.by_poll + stats.by_block, 2000);
        assert_eq!(stats.timeouts, 0);
    }
}

#[test]
fn a_wait_without_a_sample_times_out() {
    let bus = Bus::open(&unique_ns("tmo"), "test").unwrap();
    let _publisher = bus.publisher::<State>().unwrap();
    let mut waiter = bus.waiter::<State>(4, Duration::from_micros(5)).unwrap();
    assert_eq!(waiter.next(Duration::from_millis(2)).unwrap(), None);
    assert_eq!(waiter.stats().timeouts, 1);
    // a zero timeout never blocks
    assert_eq!(waiter.next(Duration::ZERO).unwrap(), None);
}

#[test]
fn opening_the_bus_leaves_termination_signals_to_the_process() {
    let bus = Bus::open(&unique_ns("sig"), "test").unwrap();
    let _p = bus.publisher::<State>().unwrap();
    let _s = bus.subscriber::<State>(4).unwrap();
    let _l = bus.listener(Event::STATE_READY).unwrap();
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let caught = status
        .lines()
        .find_map(|l| l.strip_prefix("SigCgt:"))
        .unwrap()
        .trim();
    let mask = u64::from_str_radix(caught, 16).unwrap();
    for sig in [libc::SIGINT, libc::SIGTERM] {
        assert_eq!(
            mask & (1 << (sig - 1)),
            0,
            "signal {sig} is caught after Bus::open"
        );
    }
}

#[test]
fn bad_names_are_refused_with_a_reason() {
    let e = Bus::open("r4/evil", "test").err().unwrap().to_string();
    assert_eq!(
        e,
        "the namespace \"r4/evil\" is not valid: only letters, digits, '_' and '-' are allowed"
    );
    let e = Bus::open("r4ok", "").err().unwrap().to_string();
    assert_eq!(e, "the node name \"\" is not valid: it is empty");
}
