//! Per-tick cost of each piece of the loop, and of the whole in-process tick.

use criterion::{Criterion, black_box, criterion_group, criterion_main};
use r4_bus::Name;
use r4_config::ConfigSource;
use r4_plant::{Hardware, SimPlant};
use r4_stack::ControllerHost;

fn pieces(c: &mut Criterion) {
    let src = ConfigSource::builtin();
    let robot = src.robot().unwrap();
    let scenario = src.scenario("paper-20g-200g", &robot).unwrap();
    let dt = robot.dt();
    let mut plant = SimPlant::new(scenario.plant_params(&robot)).unwrap();
    c.bench_function("plant_step_rk4", |b| {
        b.iter(|| plant.write(black_box(&r4_model::Vector4::new(0.1, -0.1, 0.1, -0.1))))
    });

    let r = robot.robot();
    let x = r4_model::Vector3::new(-0.05, 0.07, -0.55);
    let q = r.ik(&x).unwrap();
    c.bench_function("fk_warm_start", |b| {
        b.iter(|| {
            r.fk(
                black_box(&q),
                black_box(&(x + r4_model::Vector3::new(1e-5, 0.0, 0.0))),
            )
        })
    });

    let state0 = r4_bus::State {
        x: scenario.initial_position,
        q: r.ik(&r4_model::Vector3::from(scenario.initial_position))
            .unwrap()
            .into(),
        ..Default::default()
    };
    let plan = r4_stack::sim::plan_from(&robot, &scenario, &state0, 1).unwrap();
    let k = plan.cycles_start_tick() + 321;
    c.bench_function("trajectory_reference", |b| {
        b.iter(|| plan.reference(black_box(k)))
    });

    let reference = plan.reference(k);
    let mut state = state0;
    state.x = reference.x_d;
    state.q = reference.q_d;
    state.tick = k;
    // every shipped instance whose law runs in this process
    for name in src.controller_names() {
        let (_, cfg) = src.controller(&name).unwrap();
        let Some(law) = cfg.build(r, dt) else {
            continue;
        };
        let mut host = ControllerHost::new(Name::new(&name).unwrap(), law, r, dt);
        c.bench_function(&format!("controller_{name}"), |b| {
            b.iter(|| host.step(black_box(&state), Some(black_box(&reference))))
        });
    }
}

/// The safety supervisor's judgement of one tick (every check passing: the common case, and
/// the longest, since a violation returns at its first finding).
fn supervisor(c: &mut Criterion) {
    let robot = ConfigSource::builtin().robot().unwrap();
    let limits = r4_stack::supervisor::Limits::from_settings(&robot.safety);
    let mut sup = r4_stack::supervisor::Supervisor::new(limits);
    let state = r4_bus::State {
        q: [0.47; 4],
        q_dot: [3.0, -2.0, 1.0, -1.5],
        x: [0.05, -0.03, -0.54],
        x_dot: [1.2, -0.8, 0.1],
        ..Default::default()
    };
    let x_d = [0.051, -0.031, -0.54];
    c.bench_function("safety_supervisor_tick", |b| {
        b.iter(|| sup.tick(black_box(&state), black_box(Some(&x_d)), true))
    });
}

criterion_group!(benches, pieces, supervisor);
criterion_main!(benches);
