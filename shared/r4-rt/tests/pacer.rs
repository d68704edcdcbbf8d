//! Pacer behaviour: tick numbering, exact deadlines, overrun policies, signals during sleep.
//! Timing is only ever bounded from below (what sleeping guarantees), never from above: this
//! machine's latencies are noisy.

use r4_rt::{Overrun, Pacer, now_ns};
use std::time::Duration;

const MS: u64 = 1_000_000;

fn check_wake_invariants(p: &Pacer, w: &r4_rt::Wake) {
    assert_eq!(
        w.deadline_ns,
        p.t0_ns() + w.tick * p.period_ns(),
        "deadline of tick {}",
        w.tick
    );
    assert!(
        w.woke_ns >= w.deadline_ns,
        "tick {} returned before its deadline",
        w.tick
    );
    assert_eq!(w.late_ns, w.woke_ns - w.deadline_ns);
}

#[test]
fn catchup_serves_200_ticks_in_order_at_exact_deadlines() {
    let mut p = Pacer::new(MS, 100_000).with_overrun(Overrun::Catchup);
    let t0 = p.t0_ns();
    for k in 0..200 {
        let w = p.wait_next();
        assert_eq!(w.tick, k);
        assert_eq!(w.deadline_ns, t0 + k * MS);
        assert_eq!(w.skipped, 0);
        check_wake_invariants(&p, &w);
    }
    assert_eq!(p.next_tick(), 200);
    assert_eq!(p.skipped_total(), 0);
}

#[test]
fn skip_runs_200_ticks_strictly_increasing_with_skips_accounted() {
    let mut p = Pacer::new(MS, 100_000);
    assert_eq!(p.overrun(), Overrun::Skip);
    let mut expected_next = 0;
    let mut skipped = 0;
    for _ in 0..200 {
        let w = p.wait_next();
        // A noisy VM may make us skip; numbering still accounts for every period.
        assert_eq!(w.tick, expected_next + w.skipped);
        check_wake_invariants(&p, &w);
        skipped += w.skipped;
        expected_next = w.tick + 1;
    }
    assert_eq!(p.skipped_total(), skipped);
    assert_eq!(p.next_tick(), 200 + skipped);
}

#[test]
fn skip_jumps_past_a_stall_to_the_next_future_deadline() {
    let mut p = Pacer::new(MS, 0);
    // Tick 0 is due 1 ms after `new`; stall 5.5 ms, so ticks 0..=4 are certainly past.
    std::thread::sleep(Duration::from_micros(5_500));
    let entered = now_ns();
    let w = p.wait_next();
    assert!(w.skipped >= 5, "skipped {}", w.skipped);
    assert_eq!(w.tick, w.skipped);
    assert!(
        w.deadline_ns >= entered,
        "Skip must wait for a future deadline"
    );
    assert!(
        w.overrun_ns >= 4_500_000,
        "tick 0 was missed by at least 4.5 ms"
    );
    check_wake_invariants(&p, &w);
    // The next tick follows on without another skip unless the machine stalled again.
    let w2 = p.wait_next();
    assert_eq!(w2.tick, w.tick + 1 + w2.skipped);
    check_wake_invariants(&p, &w2);
}

#[test]
fn catchup_serves_every_missed_deadline_late_and_in_order() {
    let mut p = Pacer::new(MS, 0).with_overrun(Overrun::Catchup);
    std::thread::sleep(Duration::from_micros(5_500));
    let first = p.wait_next();
    assert_eq!(first.tick, 0);
    assert!(
        first.late_ns >= 4_500_000,
        "tick 0 late by {} ns",
        first.late_ns
    );
    // Entry precedes return: the overrun seen on entry cannot exceed the lateness on return.
    assert!(first.overrun_ns >= 4_500_000 && first.overrun_ns <= first.late_ns);
    for k in 1..8 {
        let w = p.wait_next();
        assert_eq!(w.tick, k);
        assert_eq!(w.skipped, 0);
        check_wake_invariants(&p, &w);
    }
}

#[test]
fn pacer_starting_at_aligns_to_a_given_epoch() {
    let t0 = now_ns() + 2 * MS;
    let mut p = Pacer::starting_at(t0, MS, 50_000);
    let w = p.wait_next();
    assert_eq!((w.tick, w.deadline_ns), (0, t0));
    assert!(w.woke_ns >= t0);
}

extern "C" fn ignore_signal(_: libc::c_int) {}

#[test]
fn signals_during_the_sleep_neither_end_it_early_nor_shift_deadlines() {
    // SAFETY: installs a handler that does nothing, without SA_RESTART, so clock_nanosleep in
    // the pacer really sees EINTR.
    unsafe {
        let mut action: libc::sigaction = std::mem::zeroed();
        action.sa_sigaction = ignore_signal as *const () as libc::sighandler_t;
        libc::sigemptyset(&mut action.sa_mask);
        assert_eq!(
            libc::sigaction(libc::SIGUSR1, &action, std::ptr::null_mut()),
            0
        );
    }
    let (tx, rx) = std::sync::mpsc::channel();
    let pacer_thread = std::thread::spawn(move || {
        // SAFETY: pthread_self has no preconditions.
        let _ = tx.send(unsafe { libc::pthread_self() } as usize);
        let mut p = Pacer::new(20 * MS, 0).with_overrun(Overrun::Catchup);
        (0..5)
            .map(|_| (p.wait_next(), p.t0_ns(), p.period_ns()))
            .collect::<Vec<_>>()
    });
    let target = rx.recv().expect("the pacer thread reports its id");
    let mut sent = 0;
    while !pacer_thread.is_finished() {
        // SAFETY: the thread is alive (not finished) and handles SIGUSR1 with a no-op.
        unsafe { libc::pthread_kill(target as libc::pthread_t, libc::SIGUSR1) };
        sent += 1;
        std::thread::sleep(Duration::from_millis(1));
    }
    let wakes = pacer_thread.join().expect("the pacer thread finished");
    assert!(sent > 10, "the pacer was interrupted {sent} times");
    for (k, (w, t0, period)) in wakes.iter().enumerate() {
        assert_eq!(w.tick, k as u64);
        assert_eq!(w.deadline_ns, t0 + k as u64 * period);
        assert!(w.woke_ns >= w.deadline_ns);
    }
}
