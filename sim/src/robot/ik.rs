//! Inverse kinematics: Levenberg-Marquardt on the 6-D pose error with Sugihara's damping
//! (lambda = error energy + a small bias), joint limits enforced by clamping, and seeded
//! random restarts. The first attempt starts from the caller's seed, so the answer is the
//! solution closest to it whenever that attempt converges.

use nalgebra::{SMatrix, SVector, Vector3};
use rand::{Rng, SeedableRng};
use serde::Serialize;

use super::kinematics::{fk, jacobian_from_fk};
use super::{Joints, LOWER, Link, NUM_JOINTS, UPPER, clamp, joint_distance};
use crate::math::Pose;

#[derive(Clone, Debug)]
pub struct IkOptions {
    pub link: Link,
    pub position_tolerance: f64,
    pub rotation_tolerance: f64,
    pub max_iterations: usize,
    pub restarts: usize,
    /// Seed of the restart stream: the same call gives the same answer.
    pub seed: u64,
    /// Weight of the rotation error against the position error (metres per radian) in the
    /// descent: below 1, position first.
    pub rotation_weight: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        IkOptions {
            link: Link::Hand,
            position_tolerance: 1e-6,
            rotation_tolerance: 1e-6,
            max_iterations: 100,
            restarts: 50,
            seed: 0,
            rotation_weight: 1.0,
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct IkSolution {
    pub q: Joints,
    pub position_error: f64,
    pub rotation_error: f64,
    /// Iterations over all attempts.
    pub iterations: usize,
    pub converged: bool,
}

fn pose_error(target: &Pose, current: &Pose) -> SVector<f64, 6> {
    let dp = target.translation.vector - current.translation.vector;
    let dr: Vector3<f64> = (target.rotation * current.rotation.inverse()).scaled_axis();
    SVector::<f64, 6>::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

/// One LM descent from `q`; returns the final joints, errors and iterations used.
fn descend(target: &Pose, mut q: Joints, o: &IkOptions) -> (Joints, f64, f64, usize) {
    let mut it = 0;
    // Stall detection: a descent pinned at a joint limit or in a local minimum is abandoned
    // early, so that the restarts get the iterations.
    let mut checkpoint = f64::INFINITY;
    loop {
        let f = fk(&q, 0.0);
        let e = pose_error(target, f.pose(o.link));
        let (pe, re) = (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm());
        if (pe <= o.position_tolerance && re <= o.rotation_tolerance) || it >= o.max_iterations {
            return (q, pe, re, it);
        }
        if it % 8 == 0 {
            let err = pe + 0.1 * re;
            if err > 0.85 * checkpoint {
                return (q, pe, re, it);
            }
            checkpoint = err;
        }
        it += 1;
        let mut j: super::kinematics::Jac = jacobian_from_fk(&f, o.link);
        let mut e = e;
        if o.rotation_weight != 1.0 {
            for r in 3..6 {
                e[r] *= o.rotation_weight;
                for c in 0..NUM_JOINTS {
                    j[(r, c)] *= o.rotation_weight;
                }
            }
        }
        let energy = 0.5 * e.norm_squared();
        let lambda = energy + 1e-6;
        // Joints at a limit that the step would push past it are left out and the step solved
        // again without them: clamped afterwards, they would spend the step and stall the
        // descent short of targets the other joints reach.
        let mut dq = SVector::<f64, 7>::zeros();
        for _ in 0..NUM_JOINTS {
            let mut a: SMatrix<f64, 7, 7> = j.transpose() * j;
            for i in 0..NUM_JOINTS {
                a[(i, i)] += lambda;
            }
            let g = j.transpose() * e;
            let Some(chol) = a.cholesky() else {
                return (q, pe, re, it);
            };
            dq = chol.solve(&g);
            let mut pinned = false;
            for i in 0..NUM_JOINTS {
                let pushed_out = (q[i] <= LOWER[i] && dq[i] < 0.0) || (q[i] >= UPPER[i] && dq[i] > 0.0);
                if pushed_out && j.column(i).iter().any(|v| *v != 0.0) {
                    j.column_mut(i).fill(0.0);
                    pinned = true;
                }
            }
            if !pinned {
                break;
            }
        }
        for i in 0..NUM_JOINTS {
            q[i] += dq[i];
        }
        clamp(&mut q);
    }
}

/// IK for a world-frame `panda_hand` target from `seed`, for a robot based at `base`; `None`
/// when it does not converge.
pub fn hand_ik_in_world(base: &Pose, target_world: &Pose, seed: &Joints) -> Option<Joints> {
    let s =
        solve_ik(&(base.inverse() * target_world), seed, &IkOptions { restarts: 4, ..Default::default() });
    s.converged.then_some(s.q)
}

/// Solves for joints that put `o.link` at `target` (base frame), starting from `seed_q`.
/// Returns the converged solution closest to the seed, or the best residual found.
pub fn solve_ik(target: &Pose, seed_q: &Joints, o: &IkOptions) -> IkSolution {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(o.seed);
    let mut start = *seed_q;
    clamp(&mut start);
    let mut best: Option<IkSolution> = None;
    let mut total = 0;
    for attempt in 0..=o.restarts {
        if attempt > 0 {
            start = std::array::from_fn(|i| rng.random_range(LOWER[i]..=UPPER[i]));
        }
        let (q, pe, re, it) = descend(target, start, o);
        total += it;
        let converged = pe <= o.position_tolerance && re <= o.rotation_tolerance;
        let cand = IkSolution { q, position_error: pe, rotation_error: re, iterations: 0, converged };
        let better = match &best {
            None => true,
            Some(b) if converged && b.converged => joint_distance(&q, seed_q) < joint_distance(&b.q, seed_q),
            Some(b) => {
                converged || (!b.converged && pe + 0.1 * re < b.position_error + 0.1 * b.rotation_error)
            }
        };
        if better {
            best = Some(cand);
        }
        // The first converged answer from the seed itself is the closest one we will find.
        if converged && attempt == 0 {
            break;
        }
        if converged && attempt >= 2 {
            break;
        }
    }
    let mut b = best.expect("at least one attempt");
    b.iterations = total;
    b
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{READY, fk_link};

    fn random_q(r: &mut impl Rng) -> Joints {
        std::array::from_fn(|i| r.random_range(LOWER[i]..=UPPER[i]))
    }

    #[test]
    fn round_trips_random_reachable_poses() {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let n = 2000;
        let mut ok = 0;
        for k in 0..n {
            let q = random_q(&mut r);
            let target = fk_link(&q, Link::Hand, 0.0);
            let o = IkOptions { seed: k, ..Default::default() };
            let s = solve_ik(&target, &READY, &o);
            if s.converged {
                let got = fk_link(&s.q, Link::Hand, 0.0);
                assert!((got.translation.vector - target.translation.vector).norm() <= 1e-6);
                assert!(got.rotation.angle_to(&target.rotation) <= 1e-6);
                assert!(s.q.iter().enumerate().all(|(i, v)| *v >= LOWER[i] && *v <= UPPER[i]));
                ok += 1;
            }
        }
        assert!(ok as f64 >= 0.995 * n as f64, "{ok}/{n}");
    }

    #[test]
    fn a_nearby_seed_gives_the_nearby_solution() {
        let q = [0.3, -0.5, 0.2, -2.0, 0.1, 1.8, 0.4];
        let target = fk_link(&q, Link::Tcp, 0.0);
        let mut seed = q;
        seed[0] += 0.05;
        seed[3] -= 0.05;
        let s = solve_ik(&target, &seed, &IkOptions { link: Link::Tcp, ..Default::default() });
        assert!(s.converged);
        // Redundancy leaves a circle of solutions; the one found stays by the seed.
        assert!(joint_distance(&s.q, &seed) <= 1.5 * joint_distance(&q, &seed), "{:?}", s.q);
    }

    #[test]
    fn a_target_with_a_joint_at_its_limit_is_reached_from_a_seed_at_that_limit() {
        // The elbow folded as far as it goes, in the target and in the seed: a step that
        // pushes it further is clamped, and without leaving it out the descent stalled 6 mm
        // short (measured before the change).
        let target_q = [-0.27, -0.95, -0.84, LOWER[3], 1.57, 1.55, 1.05];
        let seed = [-0.06, -1.36, -1.09, LOWER[3], 1.41, 2.12, 1.18];
        let target = fk_link(&target_q, Link::Hand, 0.0);
        let s = solve_ik(&target, &seed, &IkOptions { restarts: 0, ..Default::default() });
        assert!(s.converged, "{} m, {} rad", s.position_error, s.rotation_error);
        assert!(s.q.iter().enumerate().all(|(i, v)| *v >= LOWER[i] && *v <= UPPER[i]));
    }

    #[test]
    fn a_low_rotation_weight_puts_the_position_first() {
        // From the folded elbow, 3 cm along -x keeping the orientation is out of reach; with
        // the rotation weighted down, the position is reached and the hand turns a little.
        let q = [-0.11, -1.36, -1.13, LOWER[3], 1.32, 2.07, 1.27];
        let mut target = fk_link(&q, Link::Hand, 0.0);
        target.translation.vector.x -= 0.03;
        let exact = solve_ik(&target, &q, &IkOptions { restarts: 0, ..Default::default() });
        assert!(!exact.converged && exact.position_error > 0.003, "{}", exact.position_error);
        let o = IkOptions { restarts: 0, rotation_weight: 0.01, ..Default::default() };
        let first = solve_ik(&target, &q, &o);
        assert!(first.position_error < 1e-3, "{}", first.position_error);
        assert!(first.rotation_error > 1e-3 && first.rotation_error < 0.2, "{}", first.rotation_error);
    }

    #[test]
    fn unreachable_targets_report_their_residual() {
        let target = Pose::translation(2.0, 0.0, 0.5);
        let s = solve_ik(&target, &READY, &IkOptions::default());
        assert!(!s.converged);
        assert!(s.position_error > 0.9);
    }
}
