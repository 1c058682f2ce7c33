//! The Franka Panda: kinematic chain, joint limits, forward kinematics, Jacobian, inverse
//! kinematics and collision geometry. Numbers from franka_description (see
//! `../shared/reference/handover_facts.md`).

mod collision;
mod ik;
mod kinematics;

pub use collision::{LinkSpheres, Sphere, gripper_compound, link_hull, link_mesh, sphere_model};
pub use ik::{IkOptions, IkSolution, hand_ik_in_world, solve_ik};
pub use kinematics::{Fk, Jac, fk, fk_link, jacobian, jacobian_from_fk, point_jacobian};

use nalgebra::{Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::math::Pose;

pub const NUM_JOINTS: usize = 7;
/// Arm joints.
pub type Joints = [f64; NUM_JOINTS];

/// Franka's documented joint position limits.
pub const LOWER: Joints = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973];
pub const UPPER: Joints = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973];
/// Joint speed limits, rad/s.
pub const VELOCITY: Joints = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61];
/// Joint acceleration limits, rad/s^2 (Franka's documented values).
pub const ACCELERATION: Joints = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0];
/// Each finger's travel (the gripper opens 0 .. 0.08).
pub const FINGER_MAX: f64 = 0.04;
pub const FINGER_SPEED: f64 = 0.2;
pub const FINGER_FORCE: f64 = 20.0;
/// Franka's TCP and GenH2R's gripper tip, along the hand's z.
pub const TCP_OFFSET: f64 = 0.1034;
pub const TIP_OFFSET: f64 = 0.108;
pub const FINGER_JOINT_Z: f64 = 0.0584;
pub const FLANGE_Z: f64 = 0.107;

/// HandoverSim's and GenH2R's initial arm configuration.
pub const READY: Joints = [0.0, -1.285, 0.0, -2.356, 0.0, 1.571, 0.785];

/// Every frame FK reports, in chain order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Link {
    Link0,
    Link1,
    Link2,
    Link3,
    Link4,
    Link5,
    Link6,
    Link7,
    Link8,
    Hand,
    LeftFinger,
    RightFinger,
    Tcp,
    Tip,
}

impl Link {
    pub const ALL: [Link; 14] = [
        Link::Link0,
        Link::Link1,
        Link::Link2,
        Link::Link3,
        Link::Link4,
        Link::Link5,
        Link::Link6,
        Link::Link7,
        Link::Link8,
        Link::Hand,
        Link::LeftFinger,
        Link::RightFinger,
        Link::Tcp,
        Link::Tip,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Link::Link0 => "panda_link0",
            Link::Link1 => "panda_link1",
            Link::Link2 => "panda_link2",
            Link::Link3 => "panda_link3",
            Link::Link4 => "panda_link4",
            Link::Link5 => "panda_link5",
            Link::Link6 => "panda_link6",
            Link::Link7 => "panda_link7",
            Link::Link8 => "panda_link8",
            Link::Hand => "panda_hand",
            Link::LeftFinger => "panda_leftfinger",
            Link::RightFinger => "panda_rightfinger",
            Link::Tcp => "tcp",
            Link::Tip => "tip",
        }
    }

    pub fn parse(s: &str) -> Option<Link> {
        Link::ALL.into_iter().find(|l| l.name() == s)
    }

    pub fn index(self) -> usize {
        self as usize
    }

    /// How many arm joints move this frame (the columns of its Jacobian that can be non-zero).
    pub fn moving_joints(self) -> usize {
        (self.index()).min(NUM_JOINTS)
    }
}

/// The robot base (panda_link0) in the world, as mounted in HandoverSim: (0.61, -0.50, 0.875),
/// +90 degrees of yaw.
pub fn base_pose() -> Pose {
    Pose::from_parts(
        Translation3::new(0.61, -0.50, 0.875),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
    )
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum JointError {
    #[error("expected {expected} joint values, got {got}")]
    Count { expected: usize, got: usize },
    #[error("joint q{joint} is {value}, not a finite number")]
    NotFinite { joint: usize, value: f64 },
    #[error("joint q{joint} = {value} is outside its limits [{lower}, {upper}]")]
    OutOfLimits { joint: usize, value: f64, lower: f64, upper: f64 },
    #[error("finger position {0} is outside [0, 0.04]")]
    Finger(f64),
}

/// Checks a joint vector given by a user: 7 finite values inside the limits.
pub fn validate_joints(q: &[f64]) -> Result<Joints, JointError> {
    if q.len() != NUM_JOINTS {
        return Err(JointError::Count { expected: NUM_JOINTS, got: q.len() });
    }
    let mut out = [0.0; NUM_JOINTS];
    for (i, &v) in q.iter().enumerate() {
        if !v.is_finite() {
            return Err(JointError::NotFinite { joint: i + 1, value: v });
        }
        if v < LOWER[i] || v > UPPER[i] {
            return Err(JointError::OutOfLimits { joint: i + 1, value: v, lower: LOWER[i], upper: UPPER[i] });
        }
        out[i] = v;
    }
    Ok(out)
}

pub fn validate_finger(w: f64) -> Result<f64, JointError> {
    if w.is_finite() && (0.0..=FINGER_MAX).contains(&w) { Ok(w) } else { Err(JointError::Finger(w)) }
}

/// Euclidean distance between two arm configurations.
pub fn joint_distance(a: &Joints, b: &Joints) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt()
}

/// Clamps joints into the limits.
pub fn clamp(q: &mut Joints) {
    for i in 0..NUM_JOINTS {
        q[i] = q[i].clamp(LOWER[i], UPPER[i]);
    }
}
