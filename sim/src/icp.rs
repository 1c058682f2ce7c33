//! Point-to-point ICP (Besl and McKay): the rigid motion that carries one cloud onto another,
//! by nearest neighbours (an exact search of a uniform grid, `nearest`) and the closed-form
//! Kabsch step (SVD). The learned policy's flow features use it on the object's and the hand's
//! points between steps.

use nalgebra::{Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::math::Pose;
use crate::nearest::Grid;

#[derive(Clone, Debug)]
pub struct IcpOptions {
    pub max_iterations: usize,
    /// Stop when an iteration moves the estimate by less than this (metres, and radians).
    pub tolerance: f64,
    /// Correspondences farther apart than this are ignored (metres).
    pub max_distance: f64,
}

impl Default for IcpOptions {
    fn default() -> Self {
        IcpOptions { max_iterations: 8, tolerance: 1e-4, max_distance: 0.05 }
    }
}

#[derive(Clone, Debug)]
pub struct IcpResult {
    /// Maps source points onto the target: `target ~ transform * source`.
    pub transform: Pose,
    /// Root-mean-square distance of the kept correspondences at the end.
    pub rmse: f64,
    pub iterations: usize,
    /// Correspondences used in the last iteration.
    pub inliers: usize,
}

/// A target cloud prepared for repeated registration.
pub struct IcpTarget {
    grid: Grid,
}

impl IcpTarget {
    /// `None` for an empty cloud, or one with a coordinate that is not finite.
    pub fn new(points: &[[f64; 3]]) -> Option<IcpTarget> {
        Some(IcpTarget { grid: Grid::new(points)? })
    }

    /// Registers `source` onto this target starting from `initial`.
    pub fn register(&self, source: &[[f64; 3]], initial: &Pose, opts: &IcpOptions) -> IcpResult {
        let mut t = *initial;
        let max_d2 = opts.max_distance * opts.max_distance;
        let mut rmse = f64::INFINITY;
        let mut inliers = 0;
        let mut iterations = 0;
        // Each source point's last nearest target point: its next is usually the same.
        let mut hints = vec![None; source.len()];
        let mut src = Vec::with_capacity(source.len());
        let mut dst = Vec::with_capacity(source.len());
        for it in 0..opts.max_iterations {
            iterations = it + 1;
            src.clear();
            dst.clear();
            let mut sq = 0.0;
            for (p, hint) in source.iter().zip(&mut hints) {
                let q = t * Point3::from(*p);
                if let Some((d2, j)) = self.grid.nearest_within(&[q.x, q.y, q.z], max_d2, *hint) {
                    *hint = Some(j);
                    src.push(q);
                    dst.push(Point3::from(*self.grid.point(j)));
                    sq += d2;
                }
            }
            inliers = src.len();
            if inliers < 3 {
                break;
            }
            rmse = (sq / inliers as f64).sqrt();
            let step = kabsch(&src, &dst);
            t = step * t;
            if step.translation.vector.norm() < opts.tolerance && step.rotation.angle() < opts.tolerance {
                break;
            }
        }
        IcpResult { transform: t, rmse, iterations, inliers }
    }
}

/// The rigid motion minimising the squared distances from `src[i]` moved to `dst[i]`.
pub fn kabsch(src: &[Point3<f64>], dst: &[Point3<f64>]) -> Pose {
    let n = src.len().min(dst.len());
    if n == 0 {
        return Pose::identity();
    }
    let cs = src[..n].iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n as f64;
    let cd = dst[..n].iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n as f64;
    let mut h = Matrix3::zeros();
    for (s, d) in src[..n].iter().zip(&dst[..n]) {
        h += (s.coords - cs) * (d.coords - cd).transpose();
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return Pose::from_parts(Translation3::from(cd - cs), UnitQuaternion::identity());
    };
    let v = vt.transpose();
    // Reflection guard: flip the last axis when det(V U^T) < 0.
    let d = (v * u.transpose()).determinant().signum();
    let r =
        v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, if d < 0.0 { -1.0 } else { 1.0 })) * u.transpose();
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = cd - rot * cs;
    Pose::from_parts(Translation3::from(t), rot)
}

/// Registers `source` onto `target` from `initial` (a convenience for one-off calls).
pub fn icp(source: &[[f64; 3]], target: &[[f64; 3]], initial: &Pose, opts: &IcpOptions) -> Option<IcpResult> {
    IcpTarget::new(target).map(|t| t.register(source, initial, opts))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn cloud(n: usize, seed: u64) -> Vec<[f64; 3]> {
        // Points on an asymmetric box surface (no symmetry for ICP to confuse).
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let mut p = [
                    r.random_range(-0.04..0.04),
                    r.random_range(-0.025..0.025),
                    r.random_range(-0.015..0.015),
                ];
                let face = r.random_range(0..3);
                let half = [0.04, 0.025, 0.015][face];
                p[face] = if r.random_bool(0.5) { half } else { -half };
                p
            })
            .collect()
    }

    fn moved(points: &[[f64; 3]], t: &Pose) -> Vec<[f64; 3]> {
        points
            .iter()
            .map(|p| {
                let q = t * Point3::from(*p);
                [q.x, q.y, q.z]
            })
            .collect()
    }

    fn motion(tx: f64, ty: f64, tz: f64, axis: Vector3<f64>, angle: f64) -> Pose {
        Pose::from_parts(
            Translation3::new(tx, ty, tz),
            UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle),
        )
    }

    #[test]
    fn kabsch_recovers_an_exact_motion() {
        let src: Vec<Point3<f64>> = cloud(50, 1).into_iter().map(Point3::from).collect();
        let t = motion(0.3, -0.2, 0.1, Vector3::new(1.0, 2.0, 3.0), 1.0);
        let dst: Vec<Point3<f64>> = src.iter().map(|p| t * p).collect();
        let k = kabsch(&src, &dst);
        assert!((k.translation.vector - t.translation.vector).norm() < 1e-12);
        assert!(k.rotation.angle_to(&t.rotation) < 1e-12);
    }

    #[test]
    fn icp_recovers_a_known_rigid_motion_between_different_samplings() {
        // A step's motion of a handed-over object: 2 cm and 8 degrees, and the two clouds are
        // different samples of the same surface (as two camera frames are).
        let truth = motion(0.012, -0.015, 0.006, Vector3::new(0.3, 1.0, -0.4), 8f64.to_radians());
        let dense = cloud(4000, 2);
        let target = moved(&dense, &truth);
        let source = cloud(300, 3);
        // From the identity (no motion prior), so with more iterations than the tracking default.
        let opts = IcpOptions { max_iterations: 50, tolerance: 1e-7, ..IcpOptions::default() };
        let r = icp(&source, &target, &Pose::identity(), &opts).unwrap();
        let dt = (r.transform.translation.vector - truth.translation.vector).norm();
        let dr = r.transform.rotation.angle_to(&truth.rotation);
        assert!(dt < 2e-3, "translation error {dt}");
        assert!(dr < 2f64.to_radians(), "rotation error {dr}");
        assert!(r.rmse < 2e-3, "rmse {}", r.rmse);
        // And it is not the identity it started from.
        assert!(truth.translation.vector.norm() > 10.0 * dt);
    }

    #[test]
    fn icp_of_identical_clouds_is_the_identity() {
        let c = cloud(200, 4);
        let r = icp(&c, &c, &Pose::identity(), &IcpOptions::default()).unwrap();
        assert!(r.transform.translation.vector.norm() < 1e-12);
        assert!(r.rmse < 1e-12);
        assert_eq!(r.iterations, 1);
    }

    #[test]
    fn empty_target_gives_none_and_empty_source_keeps_the_initial_guess() {
        assert!(icp(&cloud(10, 5), &[], &Pose::identity(), &IcpOptions::default()).is_none());
        let init = motion(0.1, 0.0, 0.0, Vector3::z(), 0.0);
        let r = icp(&[], &cloud(10, 5), &init, &IcpOptions::default()).unwrap();
        assert_eq!(r.transform, init);
        assert_eq!(r.inliers, 0);
    }
}
