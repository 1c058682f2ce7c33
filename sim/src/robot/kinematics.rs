//! Forward kinematics and the geometric Jacobian of the Panda chain.

use std::sync::LazyLock;

use nalgebra::{Quaternion, Translation3, UnitQuaternion, Vector3};

/// A 6 x 7 Jacobian.
pub type Jac = nalgebra::SMatrix<f64, 6, 7>;

use super::{FINGER_JOINT_Z, FLANGE_Z, Joints, Link, NUM_JOINTS, TCP_OFFSET, TIP_OFFSET};
use crate::math::Pose;

/// URDF joint origins (xyz, rpy) of joint1..joint7; every joint turns about its local z.
const ORIGINS: [([f64; 3], [f64; 3]); NUM_JOINTS] = [
    ([0.0, 0.0, 0.333], [0.0, 0.0, 0.0]),
    ([0.0, 0.0, 0.0], [-std::f64::consts::FRAC_PI_2, 0.0, 0.0]),
    ([0.0, -0.316, 0.0], [std::f64::consts::FRAC_PI_2, 0.0, 0.0]),
    ([0.0825, 0.0, 0.0], [std::f64::consts::FRAC_PI_2, 0.0, 0.0]),
    ([-0.0825, 0.384, 0.0], [-std::f64::consts::FRAC_PI_2, 0.0, 0.0]),
    ([0.0, 0.0, 0.0], [std::f64::consts::FRAC_PI_2, 0.0, 0.0]),
    ([0.088, 0.0, 0.0], [std::f64::consts::FRAC_PI_2, 0.0, 0.0]),
];

struct Chain {
    joints: [Pose; NUM_JOINTS],
    flange: Pose,
    hand: Pose,
}

static CHAIN: LazyLock<Chain> = LazyLock::new(|| Chain {
    joints: ORIGINS.map(|(xyz, rpy)| {
        // URDF rpy is extrinsic X-Y-Z: R = Rz(y) Ry(p) Rx(r).
        Pose::from_parts(
            Translation3::new(xyz[0], xyz[1], xyz[2]),
            UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
        )
    }),
    flange: Pose::translation(0.0, 0.0, FLANGE_Z),
    hand: Pose::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -std::f64::consts::FRAC_PI_4),
    ),
});

fn rz(q: f64) -> UnitQuaternion<f64> {
    let (s, c) = (0.5 * q).sin_cos();
    UnitQuaternion::new_unchecked(Quaternion::new(c, 0.0, 0.0, s))
}

/// Poses of every frame of [`Link::ALL`], in the base frame (panda_link0).
#[derive(Clone, Debug)]
pub struct Fk {
    pub poses: [Pose; 14],
}

impl Fk {
    pub fn pose(&self, link: Link) -> &Pose {
        &self.poses[link.index()]
    }

    /// The same frames in the world, given the base pose.
    pub fn in_frame(&self, base: &Pose) -> Fk {
        Fk { poses: self.poses.map(|p| base * p) }
    }
}

/// Forward kinematics for arm joints `q` and finger position `finger` (each finger, 0..0.04).
pub fn fk(q: &Joints, finger: f64) -> Fk {
    let c = &*CHAIN;
    let mut poses = [Pose::identity(); 14];
    let mut t = Pose::identity();
    for i in 0..NUM_JOINTS {
        t *= c.joints[i];
        t.rotation *= rz(q[i]);
        poses[i + 1] = t;
    }
    let flange = t * c.flange;
    let hand = flange * c.hand;
    poses[Link::Link8.index()] = flange;
    poses[Link::Hand.index()] = hand;
    poses[Link::LeftFinger.index()] = hand * Pose::translation(0.0, finger, FINGER_JOINT_Z);
    poses[Link::RightFinger.index()] = hand * Pose::translation(0.0, -finger, FINGER_JOINT_Z);
    poses[Link::Tcp.index()] = hand * Pose::translation(0.0, 0.0, TCP_OFFSET);
    poses[Link::Tip.index()] = hand * Pose::translation(0.0, 0.0, TIP_OFFSET);
    Fk { poses }
}

/// One frame's pose in the base frame, computing only the chain up to it.
pub fn fk_link(q: &Joints, link: Link, finger: f64) -> Pose {
    let c = &*CHAIN;
    let n = link.moving_joints();
    let mut t = Pose::identity();
    for (joint, qi) in c.joints.iter().zip(q).take(n) {
        t *= joint;
        t.rotation *= rz(*qi);
    }
    if link.index() <= NUM_JOINTS {
        return t;
    }
    let flange = t * c.flange;
    let hand = flange * c.hand;
    match link {
        Link::Link8 => flange,
        Link::Hand => hand,
        Link::LeftFinger => hand * Pose::translation(0.0, finger, FINGER_JOINT_Z),
        Link::RightFinger => hand * Pose::translation(0.0, -finger, FINGER_JOINT_Z),
        Link::Tcp => hand * Pose::translation(0.0, 0.0, TCP_OFFSET),
        Link::Tip => hand * Pose::translation(0.0, 0.0, TIP_OFFSET),
        _ => unreachable!("arm links return above"),
    }
}

/// The geometric Jacobian (rows: linear then angular velocity, base frame) of `link`'s origin
/// with respect to the 7 arm joints.
pub fn jacobian(q: &Joints, link: Link) -> Jac {
    let f = fk(q, 0.0);
    jacobian_from_fk(&f, link)
}

/// The Jacobian from an already computed FK (no repeated chain walk).
pub fn jacobian_from_fk(f: &Fk, link: Link) -> Jac {
    point_jacobian(f, link, &f.pose(link).translation.vector)
}

/// Jacobian of an arbitrary point (base frame) rigidly attached to a link.
pub fn point_jacobian(f: &Fk, link: Link, point: &Vector3<f64>) -> Jac {
    let mut j = Jac::zeros();
    for i in 0..link.moving_joints() {
        let frame = &f.poses[i + 1];
        let z = frame.rotation * Vector3::z();
        let lin = z.cross(&(point - frame.translation.vector));
        j.fixed_view_mut::<3, 1>(0, i).copy_from(&lin);
        j.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
    }
    j
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{LOWER, READY, UPPER};
    use rand::{Rng, SeedableRng};

    fn close(a: &Vector3<f64>, b: [f64; 3], tol: f64) -> bool {
        (a - Vector3::from(b)).norm() < tol
    }

    #[test]
    fn zero_configuration_matches_the_dh_table() {
        // At q = 0 the Panda is a vertical stack: flange at x = 0.088, z = 0.333+0.316+0.384-0.107.
        let f = fk(&[0.0; 7], 0.04);
        assert!(close(&f.pose(Link::Link4).translation.vector, [0.0825, 0.0, 0.649], 1e-12));
        assert!(close(&f.pose(Link::Link7).translation.vector, [0.088, 0.0, 1.033], 1e-12));
        assert!(close(&f.pose(Link::Link8).translation.vector, [0.088, 0.0, 0.926], 1e-12));
        // The hand points down (z = -z_base) and is turned -45 deg about its axis.
        let hz = f.pose(Link::Hand).rotation * Vector3::z();
        assert!(close(&hz, [0.0, 0.0, -1.0], 1e-12));
        let hx = f.pose(Link::Hand).rotation * Vector3::x();
        let s = std::f64::consts::FRAC_1_SQRT_2;
        assert!(close(&hx, [s, s, 0.0], 1e-12), "{hx:?}");
        assert!(close(&f.pose(Link::Tcp).translation.vector, [0.088, 0.0, 0.926 - 0.1034], 1e-12));
        // Fingers 0.04 either side along the hand's y.
        let l = f.pose(Link::LeftFinger).translation.vector;
        let r = f.pose(Link::RightFinger).translation.vector;
        assert!(((l - r).norm() - 0.08).abs() < 1e-12);
    }

    #[test]
    fn ready_configuration_tilts_the_hand_half_a_radian_from_vertical() {
        // Hand-checked: q1 = q3 = q5 = 0 keeps the arm in the x-z plane, where the hand's tilt
        // from vertical is q2 - q4 - q6 = -1.285 + 2.356 - 1.571 = -0.5 rad, towards +x.
        // (pybullet, an independent implementation, gives TCP (0.19567, 0, 0.61523).)
        let f = fk(&READY, 0.04);
        let hz = f.pose(Link::Hand).rotation * Vector3::z();
        assert!(close(&hz, [0.5f64.sin(), 0.0, -(0.5f64.cos())], 1e-3), "{hz:?}");
        let tcp = f.pose(Link::Tcp).translation.vector;
        assert!(close(&tcp, [0.19567, 0.0, 0.61523], 1e-5), "{tcp:?}");
    }

    #[test]
    fn fk_link_agrees_with_full_fk() {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let q: Joints = std::array::from_fn(|i| r.random_range(LOWER[i]..=UPPER[i]));
            let f = fk(&q, 0.02);
            for l in Link::ALL {
                let p = fk_link(&q, l, 0.02);
                assert!((p.translation.vector - f.pose(l).translation.vector).norm() < 1e-12);
                assert!(p.rotation.angle_to(&f.pose(l).rotation) < 1e-9);
            }
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let h = 1e-7;
        for _ in 0..100 {
            let q: Joints = std::array::from_fn(|i| r.random_range(LOWER[i] + 0.01..=UPPER[i] - 0.01));
            for link in [Link::Link4, Link::Hand, Link::Tcp, Link::Tip] {
                let j = jacobian(&q, link);
                let p0 = fk_link(&q, link, 0.0);
                for i in 0..NUM_JOINTS {
                    let mut q1 = q;
                    q1[i] += h;
                    let p1 = fk_link(&q1, link, 0.0);
                    let dv = (p1.translation.vector - p0.translation.vector) / h;
                    let dw = (p1.rotation * p0.rotation.inverse()).scaled_axis() / h;
                    let lin = j.fixed_view::<3, 1>(0, i).into_owned();
                    let ang = j.fixed_view::<3, 1>(3, i).into_owned();
                    assert!((dv - lin).norm() < 1e-5, "{link:?} q{i}: {dv:?} vs {lin:?}");
                    assert!((dw - ang).norm() < 1e-5, "{link:?} q{i}: {dw:?} vs {ang:?}");
                }
            }
        }
    }
}
