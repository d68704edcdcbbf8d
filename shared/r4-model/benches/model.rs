use criterion::{Criterion, black_box, criterion_group, criterion_main};
use r4_model::*;

fn kinematics(c: &mut Criterion) {
    let r = Robot::paper();
    let p = Vector3::new(0.05, -0.08, -0.54);
    let q = r.ik(&p).unwrap();
    c.bench_function("ik", |b| b.iter(|| r.ik(black_box(&p))));
    c.bench_function("fk_warm", |b| {
        b.iter(|| {
            r.fk(
                black_box(&q),
                black_box(&(p + Vector3::new(1e-4, 0.0, 0.0))),
            )
        })
    });
    c.bench_function("jm_and_h", |b| {
        b.iter(|| Robot::h(&r.jm(black_box(&q), black_box(&p)).unwrap()))
    });
}

criterion_group!(benches, kinematics);
criterion_main!(benches);
