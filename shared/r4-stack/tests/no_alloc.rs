//! Nothing on the per-tick path allocates: a counting global allocator over the whole loop.

#[global_allocator]
static ALLOC: r4_rt::alloc_counter::CountingAlloc = r4_rt::alloc_counter::CountingAlloc::new();

mod common;
use common::*;
use r4_rt::alloc_counter::allocations_on_this_thread;
use r4_stack::sim::Simulation;

#[test]
fn no_heap_allocation_inside_a_tick() {
    // All three laws, a swap with a blend, the gripper scenario: every path of the tick.
    let mut s = spec(
        robot(),
        "pick-place-alternating",
        &["feedforward", "adaptive", "adaptive-friction"],
    );
    s.cycles = Some(2);
    s.swaps = vec![
        (1234, "adaptive".into(), None),
        (4321, "adaptive-friction".into(), Some(0)),
    ];
    let mut sim = Simulation::new(&s).unwrap();
    // The first tick may touch lazily initialised state (thread-locals); count from the second.
    sim.step().unwrap();
    let before = allocations_on_this_thread();
    let mut ticks = 0;
    while !sim.done() {
        sim.step().unwrap();
        ticks += 1;
    }
    let allocs = allocations_on_this_thread() - before;
    assert!(ticks >= 8000, "{ticks}");
    assert_eq!(allocs, 0, "{allocs} allocations in {ticks} ticks");
    assert_eq!(sim.driver().status().active.as_str(), "adaptive-friction");
}
