//! Small pose and rotation helpers shared by the domain (nalgebra, f64).

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, Unit, UnitQuaternion, Vector3};
use rand::Rng;

/// A rigid pose (world or relative), double precision.
pub type Pose = Isometry3<f64>;

/// `[x, y, z, qx, qy, qz, qw]`, the layout of every pose h2r prints or stores.
pub fn pose_to_array(p: &Pose) -> [f64; 7] {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    [t.x, t.y, t.z, q.i, q.j, q.k, q.w]
}

/// The inverse of [`pose_to_array`]; the quaternion is normalised.
pub fn pose_from_array(a: &[f64; 7]) -> Pose {
    let q = UnitQuaternion::from_quaternion(Quaternion::new(a[6], a[3], a[4], a[5]));
    Isometry3::from_parts(Translation3::new(a[0], a[1], a[2]), q)
}

/// A uniformly distributed rotation (Shoemake's subgroup algorithm).
pub fn random_rotation<R: Rng + ?Sized>(rng: &mut R) -> UnitQuaternion<f64> {
    let u1: f64 = rng.random();
    let u2: f64 = rng.random::<f64>() * std::f64::consts::TAU;
    let u3: f64 = rng.random::<f64>() * std::f64::consts::TAU;
    let a = (1.0 - u1).sqrt();
    let b = u1.sqrt();
    UnitQuaternion::from_quaternion(Quaternion::new(b * u3.cos(), a * u2.sin(), a * u2.cos(), b * u3.sin()))
}

/// A uniformly distributed unit vector.
pub fn random_unit_vector<R: Rng + ?Sized>(rng: &mut R) -> Unit<Vector3<f64>> {
    let z: f64 = rng.random_range(-1.0..=1.0);
    let phi: f64 = rng.random::<f64>() * std::f64::consts::TAU;
    let r = (1.0 - z * z).max(0.0).sqrt();
    Unit::new_normalize(Vector3::new(r * phi.cos(), r * phi.sin(), z))
}

/// A point drawn uniformly from the axis-aligned box `[lo, hi]`.
pub fn uniform_in_box<R: Rng + ?Sized>(rng: &mut R, lo: [f64; 3], hi: [f64; 3]) -> Point3<f64> {
    Point3::new(
        rng.random_range(lo[0]..=hi[0]),
        rng.random_range(lo[1]..=hi[1]),
        rng.random_range(lo[2]..=hi[2]),
    )
}

/// Any unit vector perpendicular to `v`.
pub fn any_perpendicular(v: &Vector3<f64>) -> Unit<Vector3<f64>> {
    let other = if v.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    Unit::new_normalize(v.cross(&other))
}

/// The rotation whose z axis is `z` and whose y axis is `y` (made orthogonal to `z`).
pub fn rotation_from_zy(z: &Vector3<f64>, y: &Vector3<f64>) -> UnitQuaternion<f64> {
    let z = z.normalize();
    let y = (y - z * z.dot(y)).normalize();
    let x = y.cross(&z);
    let m = nalgebra::Matrix3::from_columns(&[x, y, z]);
    UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(m))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn pose_array_round_trip() {
        let p = Pose::new(Vector3::new(0.1, -0.2, 0.3), Vector3::new(0.4, 0.5, -0.6));
        let q = pose_from_array(&pose_to_array(&p));
        assert!((p.translation.vector - q.translation.vector).norm() < 1e-12);
        assert!(p.rotation.angle_to(&q.rotation) < 1e-12);
    }

    #[test]
    fn random_rotations_are_uniform_enough() {
        // The mean of R * e_z over uniform SO(3) is zero; each axis' third moment too.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let n = 20_000;
        let mut mean = Vector3::zeros();
        for _ in 0..n {
            mean += random_rotation(&mut rng) * Vector3::z();
        }
        mean /= n as f64;
        assert!(mean.norm() < 0.03, "mean {mean:?}");
    }

    #[test]
    fn frame_from_axes_is_right_handed() {
        let r = rotation_from_zy(&Vector3::new(0.0, 0.0, 2.0), &Vector3::new(0.3, 1.0, 0.5));
        let m = r.to_rotation_matrix();
        assert!((m.matrix().determinant() - 1.0).abs() < 1e-12);
        assert!((r * Vector3::z() - Vector3::z()).norm() < 1e-12);
    }
}
