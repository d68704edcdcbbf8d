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

/// The 3×3 factor-and-solve every dynamics evaluation, FK iteration and H makes: r4's unrolled
/// one beside nalgebra's (the same bits, `cholesky.rs`), in one run.
fn cholesky(c: &mut Criterion) {
    let r = Robot::paper();
    let p = Vector3::new(0.05, -0.08, -0.54);
    let jm = r.jm(&r.ik(&p).unwrap(), &p).unwrap();
    let a = Matrix3::from_diagonal_element(0.825) + jm.transpose() * jm * 0.012;
    let b = Vector3::new(1.0, -2.0, 0.5);
    c.bench_function("cholesky3_solve_r4", |bn| {
        bn.iter(|| Cholesky3::new(black_box(&a)).map(|ch| ch.solve(black_box(&b))))
    });
    c.bench_function("cholesky3_solve_nalgebra", |bn| {
        bn.iter(|| black_box(a).cholesky().map(|ch| ch.solve(black_box(&b))))
    });
}

criterion_group!(benches, kinematics, cholesky);
criterion_main!(benches);
