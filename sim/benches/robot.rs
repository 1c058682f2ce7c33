//! Criterion benchmarks of the Panda model: FK, Jacobian, IK and grasp-set generation.
//! `cargo bench -p h2r-sim --bench robot`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use h2r_sim::grasps::grasp_set;
use h2r_sim::objects::procedural;
use h2r_sim::robot::{self, IkOptions, LOWER, Link, READY, UPPER};
use rand::{Rng, SeedableRng};

fn random_q(r: &mut impl Rng) -> [f64; 7] {
    std::array::from_fn(|i| r.random_range(LOWER[i]..=UPPER[i]))
}

fn kinematics(c: &mut Criterion) {
    let q = READY;
    c.bench_function("fk_all_links", |b| b.iter(|| robot::fk(black_box(&q), 0.04)));
    c.bench_function("fk_hand", |b| b.iter(|| robot::fk_link(black_box(&q), Link::Hand, 0.04)));
    c.bench_function("jacobian_hand", |b| b.iter(|| robot::jacobian(black_box(&q), Link::Hand)));
}

fn ik(c: &mut Criterion) {
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let targets: Vec<_> = (0..256).map(|_| robot::fk_link(&random_q(&mut r), Link::Hand, 0.0)).collect();
    let mut k = 0;
    c.bench_function("ik_random_reachable_from_ready", |b| {
        b.iter(|| {
            k = (k + 1) % targets.len();
            robot::solve_ik(
                black_box(&targets[k]),
                &READY,
                &IkOptions { seed: k as u64, ..Default::default() },
            )
        })
    });
}

fn grasps(c: &mut Criterion) {
    let objects: Vec<_> = (0..16).map(procedural).collect();
    let mut k = 0;
    let mut g = c.benchmark_group("grasps");
    g.sample_size(20);
    g.bench_function("grasp_set_per_object", |b| {
        b.iter(|| {
            k = (k + 1) % objects.len();
            grasp_set(black_box(&objects[k]))
        })
    });
    g.finish();
}

criterion_group!(benches, kinematics, ik, grasps);
criterion_main!(benches);
