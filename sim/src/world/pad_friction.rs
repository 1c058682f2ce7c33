//! The pads' friction, where rapier's contacts let a held object move. A rubber patch pressed
//! on the object resists the object's turn about the closing axis up to a torque in
//! proportion to the squeeze: the soft-finger contact model (MuJoCo's torsional friction,
//! PyBullet's spinning friction). Rapier's contacts resist a turn about their normal only
//! between points of one manifold, and how the squeeze splits among a finger's points is the
//! solver's pick of a statically indeterminate load: often one pad ball carries most of it,
//! and the object turns about that ball almost freely (on t0 test scene 3780, at 20 N on each
//! finger, 0.4 kg held 5 cm off its centre of mass turned 2.8 rad in 0.7 s and fell). Their
//! friction along the pads is not static either: a held object creeps under a steady load
//! (on t0 train scene 15340 a 53 g box slid 1.5 cm towards the fingertips in 1.2 s of the
//! retreat and fell; every object of 0.6 kg or more on train scenes 0..1000 slid out).
//!
//! Each finger touching the object while the gripper closes gets a joint to it with no axis
//! locked and velocity motors, target relative speed zero: about the finger's closing axis at
//! most `finger_torsion * finger_force` of torque, and along each of the pad's two directions
//! at most `finger_slip_friction * finger_force` of force. That is Coulomb friction about and
//! along the pad at the specified squeeze, solved together with the contacts; it goes when
//! the finger loses the object.

use rapier3d::prelude::*;

use super::{Gripper, World};

/// The motor's damping (N m s / rad): high enough that the torque cap, not the damping,
/// decides once the object turns at all (2 mrad/s at the cap of 0.1 N m).
const DAMPING: f32 = 50.0;

/// The slide motors' damping (N s / m): likewise, the force cap decides once the object
/// slides at all (5 mm/s at the cap of 10 N).
const SLIP_DAMPING: f32 = 2000.0;

impl World {
    /// Adds or removes each finger's friction joint to match its contact with the
    /// object; before each physics step.
    pub(super) fn update_pad_friction(&mut self) {
        let torque = (self.config.finger_torsion * self.config.finger_force) as f32;
        let slip = (self.config.finger_slip_friction * self.config.finger_force) as f32;
        let squeezing = self.gripper == Gripper::Close && (torque > 0.0 || slip > 0.0);
        for i in 0..2 {
            let touching = squeezing && self.finger_touch[i];
            match (touching, self.friction_joints[i]) {
                (true, None) => {
                    let finger = self.finger_bodies[i];
                    let at = *self.physics.bodies[finger].position();
                    let object = *self.physics.bodies[self.object_body].position();
                    // The joint's x axis along the finger's y, its closing axis.
                    let frame1 = Pose::rotation(Vector::Z * std::f32::consts::FRAC_PI_2);
                    let mut joint = GenericJointBuilder::new(JointAxesMask::empty())
                        .local_frame1(frame1)
                        .local_frame2(object.inverse() * at * frame1)
                        .contacts_enabled(true);
                    let motors = [
                        (JointAxis::AngX, DAMPING, torque),
                        (JointAxis::LinY, SLIP_DAMPING, slip),
                        (JointAxis::LinZ, SLIP_DAMPING, slip),
                    ];
                    for (axis, damping, cap) in motors {
                        joint = joint
                            .motor_model(axis, MotorModel::ForceBased)
                            .motor_velocity(axis, 0.0, damping)
                            .motor_max_force(axis, cap);
                    }
                    let j = self.physics.impulse_joints.insert(finger, self.object_body, joint, true);
                    self.friction_joints[i] = Some(j);
                }
                (false, Some(j)) => {
                    self.physics.impulse_joints.remove(j, true);
                    self.friction_joints[i] = None;
                }
                _ => {}
            }
        }
    }
}
