//! The Panda's kinematics checked against pybullet, an independent implementation of the same
//! robot description (franka_panda/panda.urdf from pybullet_data), over random configurations.
//! Skips with a message where pybullet is missing, unless H2R_REQUIRE_CROSSCHECKS=1 (CI).

mod common;

use std::io::Write;
use std::process::{Command, Stdio};

use h2r_sim::math::pose_from_array;
use h2r_sim::robot::{self, LOWER, Link, UPPER};
use rand::{Rng, SeedableRng};

#[test]
fn fk_matches_two_independent_implementations() {
    if !common::crosscheck_available("pybullet", "pip install pybullet numpy") {
        return;
    }
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(2026);
    let configs: Vec<Vec<f64>> = (0..500)
        .map(|_| {
            let mut c: Vec<f64> = (0..7).map(|i| r.random_range(LOWER[i]..=UPPER[i])).collect();
            c.push(r.random_range(0.0..=0.04));
            c
        })
        .collect();
    let input = serde_json::json!({ "configs": configs }).to_string();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/python/fk_pybullet.py");
    let mut child = Command::new("python3")
        .arg(script)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(input.as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // Every URDF link from panda_link1 to the fingers (tcp and tip are not URDF links).
    let names = &Link::ALL[1..12];
    // pybullet computes in single precision; the direct URDF evaluation in float64.
    for (key, tol) in [("pybullet", 1e-6), ("urdf", 1e-9)] {
        let mut worst = (0.0f64, 0.0f64);
        for (k, c) in configs.iter().enumerate() {
            let q: [f64; 7] = c[..7].try_into().unwrap();
            let f = robot::fk(&q, c[7]);
            for &l in names {
                let a: Vec<f64> =
                    v[key][k][l.name()].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
                let theirs = pose_from_array(&a.try_into().unwrap());
                let ours = f.pose(l);
                let dp = (ours.translation.vector - theirs.translation.vector).norm();
                let dr = ours.rotation.angle_to(&theirs.rotation);
                worst = (worst.0.max(dp), worst.1.max(dr));
                assert!(dp < tol, "{key}: {} at {:?}: position off by {dp}", l.name(), c);
                assert!(dr < tol, "{key}: {} at {:?}: rotation off by {dr}", l.name(), c);
            }
        }
        eprintln!(
            "{key}: worst deviation over {} configurations: {:.2e} m, {:.2e} rad",
            configs.len(),
            worst.0,
            worst.1
        );
    }
}
