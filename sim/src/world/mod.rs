//! One handover episode's physical world (rapier3d): the table, the object (dynamic, held by
//! the human through a stiff spring until release), the human hand (kinematic, following the
//! scene's playback), the arm's links (kinematic, following the joint-position controller at
//! the Panda's speed limits) and two fingers (dynamic, on prismatic joints whose motors close
//! with a bounded force and stop on contact). Every physics step it applies HandoverSim's
//! release and outcome rules.

mod contacts;
mod pad_friction;
mod pads;

use std::sync::Arc;

use nalgebra::Point3;
use rapier3d::prelude::*;

use crate::config::SimConfig;
use crate::geometry;
use crate::hand::HandCapsule;
use crate::math::Pose as DPose;
use crate::robot::{self, ACCELERATION, FINGER_JOINT_Z, FINGER_MAX, Joints, Link, VELOCITY};
use crate::rules::{Outcome, Status};
use crate::scene::{Playback, Scene, TABLE_HEIGHT};

/// The table: top at H, surface centred on (0.61, 0.28).
pub const TABLE_CENTRE: [f64; 3] = [0.61, 0.28, TABLE_HEIGHT];
pub const TABLE_HALF: [f64; 3] = [0.6, 0.5, 0.025];

const G_TABLE: Group = Group::GROUP_1;
const G_OBJECT: Group = Group::GROUP_2;
const G_HAND: Group = Group::GROUP_3;
const G_ARM: Group = Group::GROUP_4;
const G_FINGER: Group = Group::GROUP_5;

/// A collider of a finger (its hull or a pad): its friction and what it touches.
fn finger_part(builder: ColliderBuilder) -> ColliderBuilder {
    // Rubber pads: 2.0, averaged (rapier's default rule) with the object's 0.5-1.0, gives
    // 1.25-1.5 at the grip. Against rapier's soft contacts the object creeps out of a grip
    // at 1.0 (0.75-1.0): the expert's drops were 27 and 35 on 500 t0 test and val scenes,
    // 19 and 24 with 2.0 (1.5: 25 and 28).
    builder
        .friction(2.0)
        .collision_groups(groups(G_FINGER, G_TABLE | G_OBJECT | G_HAND))
        .active_collision_types(ActiveCollisionTypes::default() | ActiveCollisionTypes::KINEMATIC_KINEMATIC)
}

fn groups(member: Group, filter: Group) -> InteractionGroups {
    InteractionGroups::new(member, filter, InteractionTestMode::And)
}

/// Arm links that carry geometry, in FK order.
const ARM_LINKS: [Link; 9] = [
    Link::Link0,
    Link::Link1,
    Link::Link2,
    Link::Link3,
    Link::Link4,
    Link::Link5,
    Link::Link6,
    Link::Link7,
    Link::Hand,
];

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Gripper {
    Open,
    Close,
}

/// Why the human let go, and when.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Release {
    /// Both finger pads touched the object for the hold time.
    Pads,
    /// Another part of the robot touched it for the hold time.
    RobotContact,
    /// The object drifted from its scripted pose (GenH2R).
    Drift,
}

pub struct World {
    pub config: SimConfig,
    pub scene: Arc<Scene>,
    pub playback: Playback,
    physics: PhysicsWorld,
    base: DPose,
    object_body: RigidBodyHandle,
    object_collider: ColliderHandle,
    anchor_body: RigidBodyHandle,
    grip: Option<ImpulseJointHandle>,
    hand_body: RigidBodyHandle,
    hand_collider: ColliderHandle,
    table_collider: ColliderHandle,
    link_bodies: Vec<RigidBodyHandle>,
    link_colliders: Vec<ColliderHandle>,
    finger_bodies: [RigidBodyHandle; 2],
    finger_colliders: [ColliderHandle; 2],
    /// Each finger's pad contacts: small balls on its inner face, in the pad box.
    pad_colliders: [Vec<ColliderHandle>; 2],
    finger_joints: [ImpulseJointHandle; 2],
    /// Each finger's friction joint to the object while it squeezes it (`pad_friction`).
    friction_joints: [Option<ImpulseJointHandle>; 2],
    /// Whether each finger touched the object after the last physics step (the rules'
    /// contacts, kept for `pad_friction` so the next step need not query them again).
    finger_touch: [bool; 2],
    hand_caps: Vec<HandCapsule>,
    /// Arm joint positions and the controller's targets.
    pub q: Joints,
    pub q_target: Joints,
    /// The joints whose link poses the physics last received.
    q_applied: Joints,
    /// Arm joint velocities of the controller.
    qd: Joints,
    gripper: Gripper,
    /// The common position target of both fingers.
    finger_target: f64,
    /// Physics frames done (time = frame * dt).
    pub frame: u64,
    pad_frames: u32,
    other_frames: u32,
    success_frames: u32,
    pub release: Option<(Release, u64)>,
    pub outcome: Option<Outcome>,
    /// Which robot link touched the human, for a human-contact outcome.
    pub human_contact_link: Option<Link>,
}

impl World {
    pub fn new(scene: Arc<Scene>, config: SimConfig) -> World {
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::new(0.0, 0.0, -9.8);
        physics.integration_parameters.dt = config.physics_dt as f32;
        // Objects and fingers are centimetres across: scale rapier's tolerances (allowed
        // penetration, prediction distance) down from their metre-sized defaults.
        physics.integration_parameters.length_unit = 0.1;
        let base = robot::base_pose();
        let playback = Playback::new(&scene);

        // Table.
        let table = physics.bodies.insert(RigidBodyBuilder::fixed().translation(Vector::new(
            TABLE_CENTRE[0] as f32,
            TABLE_CENTRE[1] as f32,
            (TABLE_CENTRE[2] - TABLE_HALF[2]) as f32,
        )));
        let table_collider = physics.colliders.insert_with_parent(
            ColliderBuilder::cuboid(TABLE_HALF[0] as f32, TABLE_HALF[1] as f32, TABLE_HALF[2] as f32)
                .friction(0.8)
                .collision_groups(groups(G_TABLE, G_OBJECT | G_FINGER)),
            table,
            &mut physics.bodies,
        );

        // The object, dynamic, at its scripted start pose.
        let start = scene.object_pose(0.0);
        let object_body =
            physics.bodies.insert(RigidBodyBuilder::dynamic().pose(geometry::pose(&start)).can_sleep(false));
        let volume = scene.object.mesh.properties().volume.max(1e-7);
        let density = scene.object.mass / volume;
        let parts: Vec<(Pose, SharedShape)> = geometry::convex_parts(&scene.object.parts)
            .into_iter()
            .map(|c| (Pose::IDENTITY, SharedShape::new(c)))
            .collect();
        let object_collider = physics.colliders.insert_with_parent(
            ColliderBuilder::compound(parts)
                .density(density as f32)
                .friction(scene.object.friction as f32)
                // The table joins in at release: the scripted human motion may sweep a held
                // object through the table top, which the human would not do.
                .collision_groups(groups(G_OBJECT, G_ARM | G_FINGER)),
            object_body,
            &mut physics.bodies,
        );

        // The human's hold: a kinematic anchor on the scripted pose, joined to the object by a
        // stiff, damped 6-axis spring (mass-independent gains), removed at release.
        let anchor_body = physics.bodies.insert(
            RigidBodyBuilder::kinematic_position_based().can_sleep(false).pose(geometry::pose(&start)),
        );
        let mut grip = GenericJointBuilder::new(JointAxesMask::empty());
        for axis in [JointAxis::LinX, JointAxis::LinY, JointAxis::LinZ] {
            grip = grip.motor_position(axis, 0.0, 4000.0, 130.0);
        }
        for axis in [JointAxis::AngX, JointAxis::AngY, JointAxis::AngZ] {
            grip = grip.motor_position(axis, 0.0, 4000.0, 130.0);
        }
        let grip =
            Some(physics.impulse_joints.insert(anchor_body, object_body, grip.contacts_enabled(false), true));

        // The human hand: one compound of capsules, kinematic.
        let hand_caps = scene.hand.capsules();
        let hand_pose = scene.hand_pose_for(&start);
        let hand_body = physics.bodies.insert(
            RigidBodyBuilder::kinematic_position_based().can_sleep(false).pose(geometry::pose(&hand_pose)),
        );
        let caps: Vec<(Pose, SharedShape)> = hand_caps
            .iter()
            .map(|c| {
                (
                    Pose::IDENTITY,
                    SharedShape::capsule(geometry::point(&c.a), geometry::point(&c.b), c.radius as f32),
                )
            })
            .collect();
        let hand_collider = physics.colliders.insert_with_parent(
            ColliderBuilder::compound(caps)
                .collision_groups(groups(G_HAND, G_ARM | G_FINGER))
                .active_collision_types(
                    ActiveCollisionTypes::default() | ActiveCollisionTypes::KINEMATIC_KINEMATIC,
                ),
            hand_body,
            &mut physics.bodies,
        );

        // The arm: kinematic links with the convex hulls of their collision meshes.
        let q = robot::READY;
        let fk = robot::fk(&q, FINGER_MAX).in_frame(&base);
        let mut link_bodies = Vec::new();
        let mut link_colliders = Vec::new();
        for l in ARM_LINKS {
            let b = physics.bodies.insert(
                RigidBodyBuilder::kinematic_position_based()
                    .can_sleep(false)
                    .pose(geometry::pose(fk.pose(l))),
            );
            // Wrapped in a one-part compound: a compound bounds itself from its precomputed
            // local box, where a bare hull walks all its vertices every time the link moves.
            let hull = SharedShape::new(robot::link_hull(l).expect("arm links have meshes"));
            let shape = SharedShape::compound(vec![(Pose::IDENTITY, hull)]);
            let c = physics.colliders.insert_with_parent(
                ColliderBuilder::new(shape)
                    .friction(0.8)
                    .collision_groups(groups(G_ARM, G_OBJECT | G_HAND))
                    .active_collision_types(
                        ActiveCollisionTypes::default() | ActiveCollisionTypes::KINEMATIC_KINEMATIC,
                    ),
                b,
                &mut physics.bodies,
            );
            link_bodies.push(b);
            link_colliders.push(c);
        }
        let hand_link = *link_bodies.last().expect("the hand link");

        // Fingers: dynamic, on prismatic joints of the hand link, motor-driven.
        let mut finger_bodies = Vec::new();
        let mut finger_colliders = Vec::new();
        let mut finger_joints = Vec::new();
        let mut pad_colliders: [Vec<ColliderHandle>; 2] = [Vec::new(), Vec::new()];
        for (link, sign) in [(Link::LeftFinger, 1.0f32), (Link::RightFinger, -1.0f32)] {
            let b = physics
                .bodies
                .insert(RigidBodyBuilder::dynamic().pose(geometry::pose(fk.pose(link))).can_sleep(false));
            let hull = robot::link_hull(link).expect("finger mesh");
            let c = physics.colliders.insert_with_parent(
                finger_part(ColliderBuilder::new(SharedShape::new(hull)).mass(0.05)),
                b,
                &mut physics.bodies,
            );
            if config.finger_pads {
                pad_colliders[finger_colliders.len()] = pads::attach(&mut physics, b, sign);
            }
            let mut joint = PrismaticJointBuilder::new(Vector::Y * sign)
                .local_anchor1(Vector::new(0.0, 0.0, FINGER_JOINT_Z as f32))
                .local_anchor2(Vector::ZERO)
                .limits([0.0, FINGER_MAX as f32])
                .contacts_enabled(false)
                .motor_model(MotorModel::ForceBased)
                .build();
            joint
                .set_motor_position(FINGER_MAX as f32, 2000.0, 60.0)
                .set_motor_max_force(config.finger_force as f32);
            let j = physics.impulse_joints.insert(hand_link, b, joint, true);
            finger_bodies.push(b);
            finger_colliders.push(c);
            finger_joints.push(j);
        }

        let mut w = World {
            config,
            scene,
            playback,
            physics,
            base,
            object_body,
            object_collider,
            anchor_body,
            grip,
            hand_body,
            hand_collider,
            table_collider,
            link_bodies,
            link_colliders,
            finger_bodies: [finger_bodies[0], finger_bodies[1]],
            finger_colliders: [finger_colliders[0], finger_colliders[1]],
            pad_colliders,
            finger_joints: [finger_joints[0], finger_joints[1]],
            hand_caps,
            q,
            q_target: q,
            q_applied: q,
            qd: [0.0; 7],
            gripper: Gripper::Open,
            finger_target: FINGER_MAX,
            friction_joints: [None, None],
            finger_touch: [false; 2],
            frame: 0,
            pad_frames: 0,
            other_frames: 0,
            success_frames: 0,
            release: None,
            outcome: None,
            human_contact_link: None,
        };
        // rapier 0.36 lets a resting kinematic body become sleep-eligible and then fails an
        // island assertion when it commits the sleep; nothing here should sleep anyway.
        for (_, b) in w.physics.bodies.iter_mut() {
            b.activation_mut().time_until_sleep = f32::INFINITY;
        }
        // No `detect_collisions` before the first step: in rapier 0.36 it leaves the jointed
        // fingers frozen in place.
        w
    }

    pub fn time(&self) -> f64 {
        self.frame as f64 * self.config.physics_dt
    }

    pub fn base(&self) -> &DPose {
        &self.base
    }

    /// Each finger's position (0 .. 0.04), measured in the physics.
    pub fn fingers(&self) -> [f64; 2] {
        let hand = self.physics.bodies[*self.link_bodies.last().expect("hand")].position();
        self.finger_bodies.map(|f| {
            let p = hand.inverse_transform_point(self.physics.bodies[f].translation());
            (p.y as f64).abs()
        })
    }

    /// The 9-D joint vector: 7 arm joints and the two fingers.
    pub fn joints9(&self) -> [f64; 9] {
        let f = self.fingers();
        let mut j = [0.0; 9];
        j[..7].copy_from_slice(&self.q);
        j[7] = f[0];
        j[8] = f[1];
        j
    }

    /// A world-frame pose of any FK frame for the current arm joints.
    pub fn link_pose(&self, link: Link) -> DPose {
        let w = self.fingers()[0];
        self.base * robot::fk_link(&self.q, link, w)
    }

    /// The object's simulated pose (world).
    pub fn object_pose(&self) -> DPose {
        geometry::from_pose(self.physics.bodies[self.object_body].position())
    }

    /// The human hand's pose (world), as the playback drives it.
    pub fn hand_pose(&self) -> DPose {
        geometry::from_pose(self.physics.bodies[self.hand_body].position())
    }

    /// The hand's capsules in the world frame.
    pub fn hand_capsules_world(&self) -> Vec<HandCapsule> {
        crate::hand::transform(&self.hand_caps, &self.hand_pose())
    }

    pub fn gripper(&self) -> Gripper {
        self.gripper
    }

    pub fn set_gripper(&mut self, g: Gripper) {
        if g == self.gripper {
            return;
        }
        self.gripper = g;
        self.finger_target = self.fingers().iter().sum::<f64>() / 2.0;
        self.drive_fingers();
    }

    /// The Panda's fingers are coupled (one motor, a symmetric rack): both track one common
    /// position target, each pushing with at most the finger force. Closing moves the target
    /// in at the finger speed but never more than a few millimetres inside where the fingers
    /// are, so the grasp stays centred. The motor keeps rapier's default, acceleration-based
    /// model (its stiffness is per unit of the finger's effective mass), so against the soft
    /// contacts the grip stays under 10 N, below the finger force: a force-based motor of
    /// 5000 N/m held no better on 500 t0 test scenes, and stiffer ones squeezed objects out
    /// (`docs/experiments/2026-12-20-landmark-expert.md`).
    fn drive_fingers(&mut self) {
        const SQUEEZE: f64 = 0.004;
        const STIFFNESS: f32 = 8000.0;
        let target = match self.gripper {
            Gripper::Open => FINGER_MAX,
            Gripper::Close => {
                let mean = self.fingers().iter().sum::<f64>() / 2.0;
                let next = self.finger_target - robot::FINGER_SPEED * self.config.physics_dt;
                next.max(mean - SQUEEZE).max(0.0)
            }
        };
        self.finger_target = target;
        for j in self.finger_joints {
            let joint = self.physics.impulse_joints.get_mut(j, true).expect("finger joint");
            joint.data.set_motor_position(JointAxis::LinX, target as f32, STIFFNESS, 120.0);
            joint.data.set_motor_max_force(JointAxis::LinX, self.config.finger_force as f32);
        }
    }

    /// Sets the arm controller's joint targets (clamped to the limits).
    pub fn set_joint_targets(&mut self, mut q: Joints) {
        robot::clamp(&mut q);
        self.q_target = q;
    }

    pub fn human_released(&self) -> bool {
        self.release.is_some()
    }

    /// Advances one physics step and applies the rules. Does nothing once decided.
    pub fn step(&mut self) {
        if self.outcome.is_some() {
            return;
        }
        let dt = self.config.physics_dt;
        // Joint-position controller within the Panda's speed and acceleration limits, moving
        // all joints together along the straight line to the target (as a PD controller with
        // equal gains does): the speed along the line is the one from which it can still stop
        // at the target (sqrt(2 a d), a and the speed cap those of the joint that limits the
        // line most), reached at no more than each joint's acceleration limit. Joints each
        // running at their own pace leave the line by millimetres within a step, enough for a
        // finger to clip the object on a grasp's last approach step; without the acceleration
        // limit the kinematic links would jerk the fingers and the held object.
        let e: [f64; 7] = std::array::from_fn(|i| self.q_target[i] - self.q[i]);
        let d = robot::joint_distance(&self.q_target, &self.q);
        let mut wanted = [0.0; 7];
        if d > 0.0 {
            let (mut a, mut v) = (f64::INFINITY, f64::INFINITY);
            for ((ei, ai), vi) in e.iter().zip(ACCELERATION).zip(VELOCITY) {
                let u = ei.abs() / d;
                if u > 0.0 {
                    a = a.min(ai / u);
                    v = v.min(vi / u);
                }
            }
            let speed = (2.0 * a * d).sqrt().min(v).min(d / dt);
            wanted = std::array::from_fn(|i| e[i] / d * speed);
        }
        let dv: [f64; 7] = std::array::from_fn(|i| wanted[i] - self.qd[i]);
        let over = (0..7).map(|i| dv[i].abs() / (ACCELERATION[i] * dt)).fold(1.0, f64::max);
        for ((q, qd), dv) in self.q.iter_mut().zip(&mut self.qd).zip(dv) {
            *qd += dv / over;
            *q += *qd * dt;
        }
        let fk = robot::fk(&self.q, 0.0).in_frame(&self.base);
        // A kinematic body given a new pose is re-bounded and re-collided; skip unmoved ones.
        let arm_moved = self.q != self.q_applied;
        if arm_moved {
            for (l, b) in ARM_LINKS.iter().zip(&self.link_bodies) {
                self.physics.bodies[*b].set_next_kinematic_position(geometry::pose(fk.pose(*l)));
            }
            self.q_applied = self.q;
        }
        // The human: the reactive rule sees the gripper tip; the hand and (until release) the
        // object's anchor follow the playback.
        let t_next = (self.frame + 1) as f64 * dt;
        let tip = Point3::from(fk.pose(Link::Tip).translation.vector);
        let before = self.playback.motion_time();
        let tau = self.playback.update(&self.scene, t_next, Some(&tip));
        let scripted = self.playback.object_pose(&self.scene);
        if tau != before || self.frame == 0 {
            self.physics.bodies[self.anchor_body].set_next_kinematic_position(geometry::pose(&scripted));
            let hand = self.scene.hand_pose_for(&scripted);
            self.physics.bodies[self.hand_body].set_next_kinematic_position(geometry::pose(&hand));
        }

        if self.gripper == Gripper::Close {
            self.drive_fingers();
        }
        self.update_pad_friction();
        self.physics.step();
        self.frame += 1;
        self.apply_rules(&scripted);
    }

    fn apply_rules(&mut self, scripted: &DPose) {
        let hold = (self.config.hold_time / self.config.physics_dt).round() as u32;
        let c = self.contacts();
        self.finger_touch = c.fingers;
        if c.human {
            self.human_contact_link = c.human_link;
            self.decide(Status::HumanContact);
            return;
        }
        // Release (HandoverSim, plus GenH2R's drift rule).
        if self.release.is_none() {
            self.pad_frames = if c.pads[0] && c.pads[1] { self.pad_frames + 1 } else { 0 };
            self.other_frames = if c.other_robot { self.other_frames + 1 } else { 0 };
            let drift = (self.object_pose().translation.vector - scripted.translation.vector).norm();
            let why = if self.pad_frames >= hold {
                Some(Release::Pads)
            } else if self.other_frames >= hold {
                Some(Release::RobotContact)
            } else if drift >= self.config.drift_release {
                Some(Release::Drift)
            } else {
                None
            };
            if let Some(why) = why {
                self.release = Some((why, self.frame));
                if let Some(g) = self.grip.take() {
                    self.physics.impulse_joints.remove(g, true);
                }
                if let Some(c) = self.physics.colliders.get_mut(self.object_collider) {
                    c.set_collision_groups(groups(G_OBJECT, G_TABLE | G_ARM | G_FINGER));
                }
            }
        }
        // A drop is judged once the human has let go: before that the hand holds the object.
        let held = c.fingers[0] && c.fingers[1];
        let below = self.object_pose().translation.vector.z < TABLE_HEIGHT;
        if self.release.is_some() && !held && (c.table || below) {
            self.decide(Status::ObjectDrop);
            return;
        }
        let hand = self.link_pose(Link::Hand).translation.vector;
        let at_goal = (hand - self.config.goal.coords).norm() <= self.config.goal_radius;
        self.success_frames =
            if held && at_goal && self.release.is_some() { self.success_frames + 1 } else { 0 };
        if self.success_frames >= hold {
            self.decide(Status::Success);
            return;
        }
        if self.frame >= self.config.max_frames() {
            self.decide(Status::Timeout);
        }
    }

    fn decide(&mut self, status: Status) {
        self.outcome = Some(Outcome { status, frame: self.frame });
    }

    /// Whether the world has reached an outcome.
    pub fn done(&self) -> bool {
        self.outcome.is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objects::ObjectSource;
    use crate::scene::{Preset, synthesize};

    fn world() -> World {
        let preset = Preset::by_name("t0").unwrap();
        let scene = synthesize(&preset, 40, &ObjectSource::Procedural).unwrap();
        World::new(Arc::new(scene), SimConfig::default())
    }

    /// Steps until the arm stands at its target, checking every frame that the joints stay on
    /// the straight line from `from` towards the target (once `from` is where they started
    /// from at rest) and within their speed and acceleration limits.
    fn run_to_target(w: &mut World, line_from: Option<Joints>, v0: Joints, frames: usize) -> (usize, Joints) {
        let dt = w.config.physics_dt;
        let mut prev = w.q;
        let mut v_prev = v0;
        for f in 0..frames {
            w.step();
            let v: [f64; 7] = std::array::from_fn(|i| (w.q[i] - prev[i]) / dt);
            for i in 0..7 {
                assert!(v[i].abs() <= VELOCITY[i] + 1e-9, "frame {f}: joint {i} at {} rad/s", v[i]);
                let a = (v[i] - v_prev[i]) / dt;
                assert!(a.abs() <= ACCELERATION[i] * (1.0 + 1e-6), "frame {f}: joint {i} at {a} rad/s2");
            }
            if let Some(from) = line_from {
                // The way gone so far is parallel to the way to go.
                let done: [f64; 7] = std::array::from_fn(|i| w.q[i] - from[i]);
                let all: [f64; 7] = std::array::from_fn(|i| w.q_target[i] - from[i]);
                let n = all.iter().map(|x| x * x).sum::<f64>().sqrt();
                let along = (0..7).map(|i| done[i] * all[i]).sum::<f64>() / n;
                let off = (0..7).map(|i| (done[i] - all[i] * along / n).powi(2)).sum::<f64>().sqrt();
                assert!(off < 1e-9, "frame {f}: {off} rad off the line");
            }
            if w.q == w.q_target {
                return (f + 1, v);
            }
            prev = w.q;
            v_prev = v;
        }
        panic!("the arm did not reach its target in {frames} frames: {:?} / {:?}", w.q, w.q_target);
    }

    #[test]
    fn the_arm_moves_all_joints_together_on_a_straight_line_within_its_limits() {
        let mut w = world();
        let from = w.q;
        let delta = [0.5, -0.3, 0.2, 0.4, -0.6, 0.3, 0.8];
        w.set_joint_targets(std::array::from_fn(|i| from[i] + delta[i]));
        let (frames, v) = run_to_target(&mut w, Some(from), [0.0; 7], 3000);
        // Along the line (1.277 rad long) joints 2, 5 and 7 limit the acceleration to 31.9
        // rad/s2 and joint 7 the speed to 4.17 rad/s: a trapezoid of 0.306 + 0.131 s.
        assert!((437..470).contains(&frames), "{frames} frames");
        // A small step lands exactly and soon.
        let from = w.q;
        w.set_joint_targets(std::array::from_fn(|i| from[i] + delta[i] * 0.02));
        let (frames, _) = run_to_target(&mut w, Some(from), v, 3000);
        assert!(frames < 130, "{frames} frames for a 0.02 rad step");
        // A target changed in mid-motion: still within the limits, and reached.
        let from = w.q;
        w.set_joint_targets(std::array::from_fn(|i| from[i] + delta[i]));
        let mut before = w.q;
        for _ in 0..100 {
            before = w.q;
            w.step();
        }
        let v0 = std::array::from_fn(|i| (w.q[i] - before[i]) / w.config.physics_dt);
        w.set_joint_targets(std::array::from_fn(|i| from[i] - delta[i] * 0.5));
        run_to_target(&mut w, None, v0, 3000);
    }
}
