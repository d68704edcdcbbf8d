//! The per-sample calls allocate nothing of their own once connections are set up.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::{Duration, Instant};

use common::unique_ns;
use r4_bus::{Bus, ControlResponse, DriverStatus, Event, Flow, Request, State, request_kind};

/// Counts allocations per thread, so other test threads do not disturb the count.
struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count() {
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(|c| c.get())
}

/// Allocations made by `f` on this thread.
fn allocations_in(f: impl FnOnce()) -> u64 {
    let before = allocations();
    f();
    allocations() - before
}

// iceoryx2 0.10 heap-allocates one small `Rc` (48 bytes) per loaned sample, inside
// `Publisher::loan_uninit`, and one per received request and loaned response on a server
// (upstream issue eclipse-iceoryx/iceoryx2#101). That is the only allocation allowed below:
// r4-bus itself adds none.
const ICEORYX_ALLOCATIONS_PER_SEND: u64 = 1;
const ICEORYX_ALLOCATIONS_PER_REQUEST: u64 = 2;

#[test]
fn publishing_receiving_notifying_and_waiting_allocate_nothing_of_their_own() {
    let bus = Bus::open(&unique_ns("alloc"), "test").unwrap();
    let mut publisher = bus.publisher::<State>().unwrap();
    let notifier = bus.notifier(Event::STATE_READY).unwrap();
    let mut subscriber = bus.subscriber::<State>(64).unwrap();
    let listener = bus.listener(Event::STATE_READY).unwrap();
    let mut waiter = bus.waiter::<State>(64, Duration::from_micros(5)).unwrap();
    let mut s = State::default();

    // [send, notify, receive, listener waits, waiter finds a sample, waiter times out]
    let mut tick = |k: u64| -> [u64; 6] {
        s.tick = k;
        [
            allocations_in(|| assert_eq!(publisher.send(&s).unwrap(), 2)),
            allocations_in(|| assert_eq!(notifier.notify().unwrap(), 2)),
            allocations_in(|| {
                assert_eq!(subscriber.receive().unwrap().map(|s| s.tick), Some(k));
                subscriber.drain(|_| {}).unwrap();
            }),
            allocations_in(|| {
                listener.timed_wait(Duration::from_millis(100)).unwrap(); // notified: at once
                listener.try_wait_all().unwrap();
            }),
            allocations_in(|| {
                assert_eq!(
                    waiter
                        .next(Duration::from_millis(100))
                        .unwrap()
                        .map(|s| s.tick),
                    Some(k)
                )
            }),
            // the spin and block paths, timing out
            allocations_in(|| {
                waiter
                    .wait_until(Instant::now() + Duration::from_micros(20), |_| Flow::Done)
                    .unwrap();
            }),
        ]
    };
    for k in 0..10 {
        tick(k); // the first calls connect the ports: they may allocate
    }
    let mut total = [0; 6];
    for k in 10..1010 {
        for (t, n) in total.iter_mut().zip(tick(k)) {
            *t += n;
        }
    }
    assert!(
        total[0] <= 1000 * ICEORYX_ALLOCATIONS_PER_SEND,
        "send allocated {} times in 1000 calls",
        total[0]
    );
    assert_eq!(
        total[1..],
        [0; 5],
        "notify, receive, wait allocated (per 1000 calls)"
    );
}

#[test]
fn answering_control_requests_allocates_nothing_of_its_own() {
    let ns = unique_ns("allocctl");
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let ns2 = ns.clone();
    let tool = std::thread::spawn(move || {
        ready_rx.recv().unwrap();
        let bus = Bus::open(&ns2, "r4-tool").unwrap();
        let mut client = bus.control_client().unwrap();
        for _ in 0..40 {
            client
                .request(Request::Status, Duration::from_secs(30))
                .unwrap();
        }
    });
    let bus = Bus::open(&ns, "driver").unwrap();
    let mut server = bus.control_server().unwrap();
    ready_tx.send(()).unwrap();
    let status = DriverStatus::default();
    let (mut answered, mut allocated_late) = (0, 0);
    while answered < 40 {
        let before = allocations();
        let n = server
            .poll(|_, _| ControlResponse::accepted(request_kind::STATUS, &status, "ok"))
            .unwrap();
        if answered >= 5 {
            allocated_late += allocations() - before; // after the first requests set up the connection
        }
        answered += n;
        std::thread::yield_now();
    }
    tool.join().unwrap();
    assert!(
        allocated_late <= 35 * ICEORYX_ALLOCATIONS_PER_REQUEST,
        "answering 35 requests allocated {allocated_late} times"
    );
}
