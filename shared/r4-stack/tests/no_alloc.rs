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

#[test]
fn no_heap_allocation_when_the_safety_supervisor_stops_resets_and_stops_again() {
    use r4_bus::{Command, Name, Reference};
    use r4_stack::driver::DriverCore;
    use r4_stack::supervisor::StopCategory;
    let robot = robot();
    let sc = scenario("paper-20g-200g", &robot);
    let plant = r4_plant::SimPlant::new(sc.plant_params(&robot)).unwrap();
    let mut o = r4_stack::sim::driver_options(&robot, &sc, r4_bus::driver_mode::LOCKSTEP, 1);
    o.safety.stop_category = StopCategory::One;
    let mut d = DriverCore::new(plant, o, vec![]);
    let name = Name::new("ctl").unwrap();
    d.activate_at_start(name);
    let tick = |d: &mut DriverCore<r4_plant::SimPlant>, torque: [f64; 4]| {
        let s = d.begin_tick();
        d.offer_reference(&Reference {
            tick: s.tick,
            x_d: s.x,
            ..Default::default()
        });
        d.offer(&Command {
            tick: s.tick,
            torque,
            controller: name,
            ..Default::default()
        });
        d.finish_tick().unwrap();
    };
    tick(&mut d, [0.0; 4]);
    let before = allocations_on_this_thread();
    // A runaway stopped (the braking hold, then torque off), a reset, an operator's stop.
    for _ in 0..5000 {
        tick(&mut d, [20.0, 0.0, 0.0, 0.0]);
    }
    let stops = d.status().safety_stops;
    d.reset_safety().unwrap();
    d.request_stop(Some(StopCategory::Zero));
    for _ in 0..100 {
        tick(&mut d, [0.0; 4]);
    }
    let allocs = allocations_on_this_thread() - before;
    assert_eq!((stops, d.status().safety_stops), (1, 2));
    assert_eq!(allocs, 0, "{allocs} allocations");
}

/// The generator plans inside its real-time loop, on an event (a hold ends, a driver restarts):
/// a scenario's plan (its approach and its cycles) is made and played without allocating. CI
/// found 406 allocations in r4-trajgen's loop when plans became a list of segments.
#[test]
fn the_generator_plans_and_publishes_without_allocating() {
    use r4_bus::{Name, State};
    use r4_stack::trajgen::Generator;
    let robot = robot();
    let sc = r4_stack::sim::with_cycles(&scenario("paper-20g-200g", &robot), Some(0));
    let mut g = Generator::new(0, 1);
    let state = |tick: u64, active: bool, x: [f64; 3]| State {
        tick,
        x,
        driver_epoch: 1,
        active: if active {
            Name::new("a").unwrap()
        } else {
            Name::NONE
        },
        ..Default::default()
    };
    // warm: the first plan and reference (lazy statics of the formatting and maths)
    g.follow(&state(0, true, sc.initial_position), &robot, &sc, || 1)
        .unwrap();
    g.next_due(10, &robot);
    let before = allocations_on_this_thread();
    let mut epoch = 1;
    for round in 0..20u64 {
        let k = 1000 * (round + 1);
        // a hold, then a controller again: a new plan from the held point, away from the start
        let away = [0.02 * (round % 3) as f64, -0.01, -0.54];
        g.follow(&state(k, false, away), &robot, &sc, || 0).unwrap();
        let planned = g
            .follow(&state(k + 1, true, away), &robot, &sc, || {
                epoch += 1;
                epoch
            })
            .unwrap();
        assert!(planned.is_some(), "round {round}: no new plan");
        while g.next_due(k + 900, &robot).is_some() {}
    }
    let allocs = allocations_on_this_thread() - before;
    assert_eq!(
        allocs, 0,
        "{allocs} allocations in 20 plans and 18 000 references"
    );
}
