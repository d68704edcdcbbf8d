//! The per-sample calls allocate nothing once connections are set up.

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

#[test]
fn publishing_receiving_notifying_and_waiting_allocate_nothing() {
    let bus = Bus::open(&unique_ns("alloc"), "test").unwrap();
    let mut publisher = bus.publisher::<State>().unwrap();
    let notifier = bus.notifier(Event::STATE_READY).unwrap();
    let mut subscriber = bus.subscriber::<State>(64).unwrap();
    let listener = bus.listener(Event::STATE_READY).unwrap();
    let mut waiter = bus.waiter::<State>(64, Duration::from_micros(5)).unwrap();
    let mut s = State::default();

    let mut tick = |k: u64| {
        let a0 = allocations();
        s.tick = k;
        publisher.send(&s).unwrap();
        let a1 = allocations();
        notifier.notify().unwrap();
        let a2 = allocations();
        assert_eq!(subscriber.receive().unwrap().map(|s| s.tick), Some(k));
        subscriber.drain(|_| {}).unwrap();
        let a3 = allocations();
        listener.timed_wait(Duration::from_millis(100)).unwrap(); // notified: returns at once
        listener.try_wait_all().unwrap();
        let a4 = allocations();
        let got = waiter.next(Duration::from_millis(100)).unwrap();
        assert_eq!(got.map(|s| s.tick), Some(k));
        let a5 = allocations();
        // the spin and block paths, timing out
        waiter.wait_until(Instant::now() + Duration::from_micros(20), |_| Flow::Done).unwrap();
        let a6 = allocations();
        if k == 500 { eprintln!("DBG {} {} {} {} {} {}", a1-a0, a2-a1, a3-a2, a4-a3, a5-a4, a6-a5); }
    };
    for k in 0..10 {
        tick(k); // first calls connect the ports: they may allocate
    }
    let before = allocations();
    for k in 10..1010 {
        tick(k);
    }
    assert_eq!(allocations() - before, 0, "the per-sample path allocated");
}

#[test]
fn answering_control_requests_allocates_nothing() {
    let ns = unique_ns("allocctl");
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let ns2 = ns.clone();
    let tool = std::thread::spawn(move || {
        ready_rx.recv().unwrap();
        let bus = Bus::open(&ns2, "r4-tool").unwrap();
        let mut client = bus.control_client().unwrap();
        for _ in 0..40 {
            client.request(Request::Status, Duration::from_secs(30)).unwrap();
        }
    });
    let bus = Bus::open(&ns, "driver").unwrap();
    let mut server = bus.control_server().unwrap();
    ready_tx.send(()).unwrap();
    let status = DriverStatus::default();
    let (mut answered, mut allocated_late) = (0, 0);
    while answered < 40 {
        let before = allocations();
        let n = server.poll(|_| ControlResponse::accepted(request_kind::STATUS, &status, "ok")).unwrap();
        if answered >= 5 {
            allocated_late += allocations() - before; // after the first requests set up the connection
        }
        answered += n;
        std::thread::yield_now();
    }
    tool.join().unwrap();
    assert_eq!(allocated_late, 0, "answering requests allocated");
}
