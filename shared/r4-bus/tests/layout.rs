//! A process built with another sample layout is refused with a sentence that says so, and the
//! processes already on the service are unaffected.

mod common;

use common::unique_ns;
use iceoryx2::prelude::ZeroCopySend;
use r4_bus::services::{Qos, Topic};
use r4_bus::{Bus, Event, State};

/// What an older build called State: another version and a smaller layout.
#[repr(C)]
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[type_name("r4.State.v0")]
struct StateV0 {
    tick: u64,
    t: f64,
    q: [f64; 4],
}

impl Topic for StateV0 {
    const SUFFIX: &'static str = State::SUFFIX;
    const QOS: Qos = State::QOS;
    const READY: Option<Event> = None;
}

/// A build that added a field but forgot to bump the version: same name, another size.
#[repr(C)]
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[type_name("r4.State.v1")]
struct StateV1Grown {
    s: State,
    extra: u64,
}

impl Topic for StateV1Grown {
    const SUFFIX: &'static str = State::SUFFIX;
    const QOS: Qos = State::QOS;
    const READY: Option<Event> = None;
}

#[test]
fn another_layout_is_refused_and_running_processes_keep_working() {
    let ns = unique_ns("layout");
    // the running stack: a driver and a controller on {ns}/state
    let driver = Bus::open(&ns, "driver").unwrap();
    let controller = Bus::open(&ns, "controller/a").unwrap();
    let mut publisher = driver.publisher::<State>().unwrap();
    let mut subscriber = controller.subscriber::<State>(16).unwrap();
    publisher
        .send(&State {
            tick: 1,
            ..Default::default()
        })
        .unwrap();

    // an out-of-date process arrives
    let running = format!(
        "(the running service carries {}, {} bytes)",
        State::layout_name(),
        std::mem::size_of::<State>()
    );
    let stale = Bus::open(&ns, "logger").unwrap();
    let err = stale
        .subscriber::<StateV0>(16)
        .err()
        .expect("a v0 subscriber was accepted");
    assert!(err.is_incompatible_layout());
    assert_eq!(
        err.to_string(),
        format!(
            "service {ns}/state carries another sample layout than this build's r4.State.v0 (48 bytes): \
             the process is out of date; rebuild it {running}"
        )
    );
    let err = stale
        .publisher::<StateV1Grown>()
        .err()
        .expect("a grown v1 publisher was accepted");
    assert_eq!(
        err.to_string(),
        format!(
            "service {ns}/state carries another sample layout than this build's r4.State.v1 ({} bytes): \
             the process is out of date; rebuild it {running}",
            std::mem::size_of::<StateV1Grown>()
        )
    );

    // the running pair is unaffected: samples still flow, in order
    for k in 2..=5 {
        publisher
            .send(&State {
                tick: k,
                ..Default::default()
            })
            .unwrap();
    }
    let mut ticks = Vec::new();
    subscriber.drain(|s| ticks.push(s.tick)).unwrap();
    assert_eq!(ticks, vec![1, 2, 3, 4, 5]);
}

#[test]
fn other_qos_settings_are_refused_as_another_build() {
    #[repr(C)]
    #[derive(Clone, Copy, Debug, ZeroCopySend)]
    #[type_name("r4.State.v1")]
    struct SameState(State);
    impl Topic for SameState {
        const SUFFIX: &'static str = State::SUFFIX;
        const QOS: Qos = Qos {
            subscriber_max_buffer_size: State::QOS.subscriber_max_buffer_size * 2,
            ..State::QOS
        };
        const READY: Option<Event> = None;
    }
    let ns = unique_ns("qos");
    let bus = Bus::open(&ns, "driver").unwrap();
    let _p = bus.publisher::<State>().unwrap();
    let err = bus.subscriber::<SameState>(16).err().unwrap().to_string();
    assert_eq!(
        err,
        format!(
            "service {ns}/state was created with other quality-of-service settings than this build asks for \
             (a smaller subscriber buffer): the processes come from different versions of r4-bus; rebuild them"
        )
    );
}
