//! RtSetup on whatever machine runs the tests: it must report, never panic, whatever the OS
//! grants; and what it grants must land on the calling thread only.

use r4_rt::{Outcome, RtConfig, RtSetup};

fn policy_of(thread: libc::pthread_t) -> libc::c_int {
    let mut policy = 0;
    let mut param = libc::sched_param { sched_priority: 0 };
    // SAFETY: `thread` is alive for the duration of the call; out-pointers are valid.
    let rc = unsafe { libc::pthread_getschedparam(thread, &mut policy, &mut param) };
    assert_eq!(rc, 0);
    policy
}

fn allowed_cpus() -> Vec<usize> {
    // SAFETY: zeroed cpu_set_t is valid; 0 = calling thread; CPU_ISSET stays within the set.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        assert_eq!(
            libc::sched_getaffinity(0, std::mem::size_of_val(&set), &mut set),
            0
        );
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect()
    }
}

#[test]
fn full_setup_reports_every_item_and_touches_only_the_calling_thread() {
    let cpus_before = allowed_cpus();
    let cpu = *cpus_before.last().expect("at least one CPU is allowed");
    // SAFETY: pthread_self has no preconditions.
    let outer = unsafe { libc::pthread_self() };
    let outer_policy = policy_of(outer);

    let config = RtConfig {
        sched_fifo_priority: Some(10),
        cpu: Some(cpu),
        lock_memory: true,
        dma_latency_zero: true,
        prefault_stack_kb: 256,
    };
    let (report, inner_policy, inner_cpus, dma_held) = std::thread::spawn(move || {
        let setup = RtSetup::apply(&config);
        // SAFETY: pthread_self has no preconditions.
        let policy = policy_of(unsafe { libc::pthread_self() });
        let cpus = allowed_cpus();
        let dma_held = setup.dma_guard().is_some();
        (setup.report().clone(), policy, cpus, dma_held)
        // `setup` drops here, releasing the DMA latency request.
    })
    .join()
    .expect("RtSetup::apply must not panic");

    println!("RtReport on this machine: {report}");
    for (name, outcome) in report.items() {
        assert_ne!(*outcome, Outcome::NotRequested, "{name} was requested");
        if let Outcome::Refused(why) = outcome {
            assert!(!why.is_empty(), "{name}: a refusal carries its reason");
        }
    }
    if report.sched_fifo.is_granted() {
        assert_eq!(inner_policy, libc::SCHED_FIFO);
    }
    if report.cpu_affinity.is_granted() {
        assert_eq!(inner_cpus, vec![cpu]);
    }
    assert_eq!(dma_held, report.dma_latency.is_granted());

    // The spawning thread keeps its own policy and affinity.
    assert_eq!(policy_of(outer), outer_policy);
    assert_eq!(allowed_cpus(), cpus_before);
}
