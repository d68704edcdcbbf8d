//! The counting allocator counts, and an r4-rt tick loop performs zero allocations.

use r4_rt::alloc_counter::{CountingAlloc, allocations_on_this_thread, count_allocations};
use r4_rt::{Heartbeat, LatencyHistogram, Overrun, Pacer, signals};
use std::hint::black_box;

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc::new();

#[test]
fn a_vec_push_counts_and_arithmetic_does_not() {
    // Push onto an empty Vec on purpose: the push's own allocation is what is measured.
    #[allow(clippy::vec_init_then_push)]
    let (_, n) = count_allocations(|| {
        let mut v = Vec::new();
        v.push(black_box(1u64));
        black_box(&v);
    });
    assert!(n >= 1, "a Vec push allocates: counted {n}");

    let (sum, n) = count_allocations(|| (0..1000u64).map(black_box).fold(0, |a, b| a ^ (b * 3)));
    black_box(sum);
    assert_eq!(n, 0);
}

#[test]
fn counts_are_per_thread() {
    // Another thread's allocations are counted there, from its own zero.
    let before = allocations_on_this_thread();
    let other = std::thread::spawn(|| {
        let start = allocations_on_this_thread();
        black_box(vec![0u8; 100]);
        allocations_on_this_thread() - start
    })
    .join()
    .expect("counting thread");
    assert_eq!(other, 1);
    black_box(before);
}

#[test]
fn the_tick_loop_path_allocates_nothing() {
    // Everything that allocates happens before the first reading.
    let mut pacer = Pacer::new(200_000, 20_000).with_overrun(Overrun::Skip);
    let mut jitter = LatencyHistogram::new();
    let mut total = LatencyHistogram::new();
    let heartbeat = Heartbeat::new();

    let before = allocations_on_this_thread();
    for _ in 0..200 {
        let wake = pacer.wait_next();
        jitter.record(wake.late_ns);
        heartbeat.beat();
        if signals::stop_requested() {
            break;
        }
    }
    black_box(jitter.percentile(99.0));
    total.merge(&jitter);
    jitter.reset();
    assert_eq!(allocations_on_this_thread() - before, 0);
    assert_eq!(heartbeat.count(), 200);
}

#[test]
fn an_audit_traces_where_its_loops_first_allocations_come_from() {
    std::thread::spawn(|| {
        let mut audit = r4_rt::alloc_counter::AllocationAudit::new(2, || 0).with_trace(2);
        let mut kept = Vec::with_capacity(5);
        for _ in 0..5 {
            audit.iteration();
            kept.push(black_box(vec![0u8; 100]));
        }
        let s = audit.summary().expect("warmed up");
        // One allocation a turn from the warm-up's turn on (the 2nd of 5); the backtraces' own
        // allocations are neither counted nor traced.
        assert_eq!(s.allocations, 4, "{s:?}");
        let traces = audit.traces();
        assert_eq!(traces.len(), 2, "{traces:?}");
        assert!(traces[0].contains("an_audit_traces_where"), "{}", traces[0]);
    })
    .join()
    .expect("audited thread");
}
