//! The simulator on situations with a known right answer.

use std::sync::Arc;

use h2r_sim::config::SimConfig;
use h2r_sim::episode::{EpisodeOptions, observer_for, run_episode};
use h2r_sim::math::Pose;
use h2r_sim::objects::ObjectSource;
use h2r_sim::policy::{Action, Idle, Motion, Observation, Policy};
use h2r_sim::robot::{self, IkOptions, Link};
use h2r_sim::rules::Status;
use h2r_sim::scene::{Preset, Scene, Trajectory, synthesize};
use h2r_sim::scripted::ScriptedGrasp;
use h2r_sim::world::{Gripper, World};
use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};

/// A scene whose object is held still at `position` by the human, turned so that the side the
/// hand leaves free faces the robot (-y).
fn static_scene(object: u64, position: [f64; 3]) -> Arc<Scene> {
    let preset = Preset::by_name("t0").unwrap();
    let mut scene =
        synthesize(&preset, object * preset.trajectories_per_object, &ObjectSource::Procedural).unwrap();
    let free = scene.hand.free_direction;
    let turn =
        UnitQuaternion::rotation_between(&free, &-Vector3::y()).unwrap_or_else(UnitQuaternion::identity);
    let pose = Pose::from_parts(Translation3::new(position[0], position[1], position[2]), turn);
    scene.trajectory = Trajectory::stationary(&pose);
    Arc::new(scene)
}

// A reachable spot in front of the robot, above the table.
const IN_FRONT: [f64; 3] = [0.61, -0.05, 1.15];

#[test]
fn doing_nothing_times_out_at_thirteen_seconds() {
    let scene = static_scene(1, IN_FRONT);
    let r = run_episode(scene, &mut Idle, &EpisodeOptions { record: false, ..Default::default() });
    assert_eq!(r.outcome.status, Status::Timeout);
    assert_eq!(r.outcome.frame, 13_000);
    assert!((r.time_s - 13.0).abs() < 1e-9);
    assert_eq!(r.steps, 100, "13 s / 0.13 s");
}

#[test]
fn a_well_placed_grasp_succeeds_and_reaches_the_goal() {
    let mut wins = 0;
    for object in [1u64, 2, 4, 5] {
        let scene = static_scene(object, IN_FRONT);
        let r = run_episode(scene.clone(), &mut ScriptedGrasp::default(), &EpisodeOptions::default());
        if r.outcome.status == Status::Success {
            wins += 1;
            let last = r.records.last().unwrap();
            let goal = SimConfig::default().goal;
            // Within the goal's reach at the end, with the object in the hand.
            assert!((last.ee_pose.translation.vector - goal.coords).norm() < 0.2);
            assert!((last.object_pose.translation.vector - last.ee_pose.translation.vector).norm() < 0.2);
            assert!(r.release.is_some());
        } else {
            eprintln!("object {object}: {:?} at frame {}", r.outcome.status, r.outcome.frame);
        }
    }
    assert!(wins >= 3, "only {wins}/4 scripted grasps succeeded");
}

/// Drives `panda_hand` straight at the human hand's palm.
struct Ram;
impl Policy for Ram {
    fn name(&self) -> String {
        "ram".into()
    }
    fn privileged(&self) -> bool {
        true
    }
    fn act(&mut self, obs: &Observation) -> Action {
        let p = obs.privileged.as_ref().unwrap();
        let target =
            Pose::from_parts(Translation3::from(p.hand_pose.translation.vector), obs.ee_pose.rotation);
        let q: [f64; 7] = obs.joints[..7].try_into().unwrap();
        let s = robot::solve_ik(&(p.base.inverse() * target), &q, &IkOptions::default());
        Action { motion: Motion::Joints(s.q), close_gripper: false }
    }
}

#[test]
fn driving_into_the_hand_is_human_contact() {
    let scene = static_scene(2, IN_FRONT);
    let r = run_episode(scene, &mut Ram, &EpisodeOptions { record: false, ..Default::default() });
    assert_eq!(r.outcome.status, Status::HumanContact);
    assert!(r.outcome.frame < 13_000);
}

#[test]
fn opening_the_gripper_after_release_drops_the_object() {
    let scene = static_scene(1, IN_FRONT);
    let cfg = SimConfig::default();
    let mut world = World::new(scene.clone(), cfg.clone());
    let mut policy = ScriptedGrasp::default();
    policy.reset(&scene);
    let mut observer = observer_for(&scene, &cfg);
    // Let the scripted policy grasp until the human lets go.
    let mut step = 0;
    while !world.human_released() && !world.done() && step < 100 {
        let cloud =
            observer.observe(step, &world.link_pose(Link::Hand), &world.object_pose(), &world.hand_pose());
        let obs = Observation {
            time: world.time(),
            frame: world.frame,
            step,
            joints: world.joints9(),
            ee_pose: world.link_pose(Link::Hand),
            cloud: &cloud,
            privileged: Some(h2r_sim::policy::Privileged {
                scene: &scene,
                object_pose: world.object_pose(),
                hand_pose: world.hand_pose(),
                motion_time: 0.0,
                human_stopped: true,
                base: *world.base(),
                goal: cfg.goal,
                goal_radius: cfg.goal_radius,
                retreat_step: cfg.retreat_step,
            }),
        };
        let a = policy.act(&obs);
        if let Motion::Joints(q) = a.motion {
            world.set_joint_targets(q);
        }
        if a.close_gripper {
            world.set_joint_targets(world.q);
            world.set_gripper(Gripper::Close);
        }
        // (Stop at the release: held this near the goal, the grasp succeeds 0.1 s later.)
        for _ in 0..cfg.steps_per_action {
            world.step();
            if world.human_released() {
                break;
            }
        }
        step += 1;
    }
    assert!(world.human_released(), "the human never let go ({:?})", world.outcome);
    assert!(!world.done(), "{:?}", world.outcome);
    // Open: the object falls to the table.
    world.set_gripper(Gripper::Open);
    for _ in 0..3000 {
        world.step();
        if world.done() {
            break;
        }
    }
    assert_eq!(world.outcome.map(|o| o.status), Some(Status::ObjectDrop));
}

#[test]
fn the_cloud_of_a_known_object_lies_on_its_surface() {
    use parry3d::query::PointQuery;
    // Put the object 0.3 m in front of the camera at READY.
    let base = robot::base_pose();
    let ee = base * robot::fk_link(&robot::READY, Link::Hand, 0.04);
    let cam = ee * h2r_sim::camera::mount();
    let at = cam * Point3::new(0.0, 0.0, 0.3);
    let scene = static_scene(3, [at.x, at.y, at.z]);
    let world = World::new(scene.clone(), SimConfig::default());
    let mut observer = observer_for(&scene, &SimConfig::default());
    let cloud = observer.observe(0, &world.link_pose(Link::Hand), &world.object_pose(), &world.hand_pose());
    assert_eq!(cloud.len(), 1024);
    let mesh = h2r_sim::geometry::trimesh(&scene.object.mesh).unwrap();
    let caps = world.hand_capsules_world();
    let obj = world.object_pose();
    let mut n_obj = 0;
    for (p, l) in cloud.points.iter().zip(&cloud.labels) {
        let w = ee * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        if *l == 0 {
            n_obj += 1;
            let local = obj.inverse() * w;
            let d = mesh.distance_to_local_point(h2r_sim::geometry::point(&local), false);
            assert!(d < 1e-3, "object point {d} m off the surface");
        } else {
            // Hand points lie on some capsule's surface.
            let d = caps
                .iter()
                .map(|c| {
                    let ab = c.b - c.a;
                    let t = ((w - c.a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
                    ((w - (c.a + ab * t)).norm() - c.radius).abs()
                })
                .fold(f64::INFINITY, f64::min);
            assert!(d < 1e-3, "hand point {d} m off the capsules");
        }
    }
    assert!(n_obj > 100, "{n_obj} object points");
}

#[test]
fn episodes_are_deterministic() {
    let scene = static_scene(4, IN_FRONT);
    let a = run_episode(scene.clone(), &mut ScriptedGrasp::default(), &EpisodeOptions::default());
    let b = run_episode(scene, &mut ScriptedGrasp::default(), &EpisodeOptions::default());
    assert_eq!(a.outcome, b.outcome);
    let ja: Vec<_> = a.records.iter().map(|r| r.joints).collect();
    let jb: Vec<_> = b.records.iter().map(|r| r.joints).collect();
    assert_eq!(ja, jb);
    assert_eq!(a.records.last().unwrap().cloud, b.records.last().unwrap().cloud);
}

#[test]
fn the_reactive_human_stops_for_good_when_the_tip_comes_close() {
    // A moving t0 scene; the arm's tip is driven at the object. Once within 0.1 m the human
    // stops, and the hand stays put from then on whatever the robot does.
    let preset = Preset::by_name("t0").unwrap();
    let scene = Arc::new(synthesize(&preset, 21, &ObjectSource::Procedural).unwrap());
    let mut world = World::new(scene.clone(), SimConfig::default());
    for _ in 0..80 {
        if world.playback.stopped_at().is_some() || world.done() {
            break;
        }
        let obj = world.object_pose().translation.vector;
        let tip = world.link_pose(Link::Tip);
        let to = obj - tip.translation.vector;
        let step = if to.norm() > 0.05 { to * (0.05 / to.norm()) } else { to };
        let target = Pose::from_parts(
            Translation3::from(world.link_pose(Link::Hand).translation.vector + step),
            tip.rotation,
        );
        let s = robot::solve_ik(&(world.base().inverse() * target), &world.q, &IkOptions::default());
        world.set_joint_targets(s.q);
        for _ in 0..130 {
            world.step();
        }
    }
    let stopped = world.playback.stopped_at().expect("the human stopped");
    assert!(stopped < scene.trajectory.duration());
    let tip = world.link_pose(Link::Tip).translation.vector;
    let _ = tip;
    let hand = world.hand_pose();
    world.set_joint_targets(robot::READY);
    for _ in 0..500 {
        world.step();
    }
    assert_eq!(world.playback.stopped_at(), Some(stopped));
    assert!((world.hand_pose().translation.vector - hand.translation.vector).norm() < 1e-6);
}

#[test]
fn the_expert_grasps_and_delivers_a_static_unobstructed_object() {
    use h2r_sim::expert::{Expert, ExpertParams};
    let mut wins = 0;
    for object in [1u64, 2, 5, 6, 8] {
        let scene = static_scene(object, IN_FRONT);
        let mut expert = Expert::new(ExpertParams::default());
        let r = run_episode(scene, &mut expert, &EpisodeOptions::default());
        // The path it followed last is resampled to Eq. 3's constant step: every step is
        // L over the 9-D joint vector except the last, which is at most L.
        let l = expert.params.step_length;
        let plan = expert.current_plan();
        assert!(plan.len() >= 2);
        let steps: Vec<f64> = plan
            .windows(2)
            .map(|w| w[0].iter().zip(&w[1]).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt())
            .collect();
        for d in &steps[..steps.len() - 1] {
            assert!(*d <= l + 1e-9, "step {d}");
        }
        assert!(*steps.last().unwrap() <= l + 1e-9);
        if r.outcome.status == Status::Success {
            wins += 1;
        } else {
            eprintln!("object {object}: {:?}", r.outcome);
        }
    }
    assert!(wins >= 4, "the expert delivered only {wins}/5 static objects");
}

#[test]
fn the_pads_hold_what_bare_fingers_let_turn_out() {
    // The scripted grasp that passes farthest from the centre of mass, on static objects
    // 70..100: with the bare finger hulls each finger touches at one point, an object held off
    // its middle turns about the line between them and falls; the pads' several contacts
    // resist the turn as a rubber patch does. (With the fingers' friction of 2.0, seven fall
    // from bare fingers and five with pads; 25..35, chosen when it was 1.0, now drop one each.)
    let mut dropped = [Vec::new(), Vec::new()];
    for object in 70u64..100 {
        let scene = static_scene(object, IN_FRONT);
        let mut held = [false; 2];
        for (k, pads) in [false, true].into_iter().enumerate() {
            // (Without the pads' torsional and slip friction: these are the contacts' own hold.)
            let config = SimConfig {
                finger_pads: pads,
                finger_torsion: 0.0,
                finger_slip_friction: 0.0,
                ..Default::default()
            };
            let options = EpisodeOptions { record: false, config };
            let r = run_episode(scene.clone(), &mut ScriptedGrasp::off_centre(), &options);
            held[k] = r.outcome.status == Status::Success;
            if r.outcome.status == Status::ObjectDrop {
                dropped[k].push(object);
            }
        }
        // (The pads are thicker than the bare hulls: where the human's fingers are near, they
        // may touch them where bare fingers do not; that is not the pads' hold failing.)
        assert!(
            !(held[0] && dropped[1].contains(&object)),
            "object {object}: held by bare fingers, dropped with pads"
        );
    }
    assert!(
        dropped[1].len() < dropped[0].len(),
        "drops without pads {:?}, with {:?}",
        dropped[0],
        dropped[1]
    );
}

/// The object's largest turn in the hand, radians, from the moment the fingers start closing
/// until they let go, and gravity's torque about the closing axis through the pads' centre
/// then (N m).
fn turn_in_hand(records: &[h2r_sim::episode::StepRecord], mass: f64) -> (f64, f64) {
    let mut first: Option<Pose> = None;
    let (mut turn, mut torque) = (0.0f64, 0.0);
    for s in records {
        let rel = s.ee_pose.inverse() * s.object_pose;
        if first.is_none() && s.joints[7] < 0.039 {
            first = Some(rel);
            let g = s.ee_pose.rotation.inverse() * Vector3::new(0.0, 0.0, -9.8 * mass);
            let lever = rel.translation.vector - Vector3::new(0.0, 0.0, robot::TCP_OFFSET);
            torque = lever.cross(&g).y.abs();
        }
        if let Some(f) = first.filter(|_| s.joints[7] > 0.001) {
            turn = turn.max(f.rotation.angle_to(&rel.rotation));
        }
    }
    (turn, torque)
}

#[test]
fn the_pads_torsional_friction_holds_an_object_that_their_contacts_let_turn() {
    // Off-centre grasps on static objects where gravity's torque about the closing axis is
    // 0.09-0.14 N m, inside the 0.2 N m that the two pads' torsional friction holds (0.005 m x
    // 20 N each): rapier's contacts alone let the object turn about the pad point that carries
    // most of the squeeze (0.48-2.8 rad, object 74 falls); with the torsion it stays within
    // 0.11 rad (`world::pad_friction`).
    for object in [8u64, 27, 29, 74] {
        let scene = static_scene(object, IN_FRONT);
        let mut turns = [0.0; 2];
        for (k, torsion) in [0.0, SimConfig::default().finger_torsion].into_iter().enumerate() {
            // (Without the slip friction, whose joint would also resist the turn.)
            let config =
                SimConfig { finger_torsion: torsion, finger_slip_friction: 0.0, ..Default::default() };
            let r = run_episode(
                scene.clone(),
                &mut ScriptedGrasp::off_centre(),
                &EpisodeOptions { record: true, config },
            );
            let (turn, torque) = turn_in_hand(&r.records, scene.object.mass);
            assert!((0.05..0.2).contains(&torque), "object {object}: gravity's torque {torque} N m");
            turns[k] = turn;
        }
        assert!(turns[0] > 0.3, "object {object}: turned {} rad without the torsion", turns[0]);
        assert!(turns[1] < 0.15, "object {object}: turned {} rad with the torsion", turns[1]);
    }
}

// A reachable spot 0.4 m from the goal, so that the retreat carries the object a while.
const FAR_FROM_GOAL: [f64; 3] = [0.61, 0.15, 1.05];

/// The scripted grasp's outcome on static object `object` at `FAR_FROM_GOAL`, made `mass`
/// kilograms, with the pads' slip friction `slip`.
fn held_as(object: u64, mass: f64, slip: f64) -> Status {
    let mut scene = (*static_scene(object, FAR_FROM_GOAL)).clone();
    let mut body = (*scene.object).clone();
    body.mass = mass;
    scene.object = Arc::new(body);
    let config = SimConfig { finger_slip_friction: slip, ..Default::default() };
    let r = run_episode(
        Arc::new(scene),
        &mut ScriptedGrasp::default(),
        &EpisodeOptions { record: false, config },
    );
    r.outcome.status
}

#[test]
fn the_pads_slip_friction_holds_what_the_finger_force_can_and_no_more() {
    // The scripted grasp on the static objects of 0..16 that it carries to the goal at 50 g,
    // made 0.8 kg: through rapier's contacts alone the object creeps along the pads and 4 of
    // 11 slide out in the retreat; the slip friction (0.5 x 20 N a finger) holds all but one.
    // Made 5 kg, more than the friction holds (2 kg), every one falls.
    let slip = SimConfig::default().finger_slip_friction;
    let carried: Vec<u64> = (0u64..16).filter(|&o| held_as(o, 0.05, slip) == Status::Success).collect();
    assert!(carried.len() >= 8, "only {carried:?} carried at 50 g: no test");
    let drops = |mass: f64, slip: f64| -> Vec<u64> {
        carried.iter().copied().filter(|&o| held_as(o, mass, slip) == Status::ObjectDrop).collect()
    };
    let (without, with) = (drops(0.8, 0.0), drops(0.8, slip));
    assert!(without.len() >= 3, "0.8 kg without the slip friction: only {without:?} dropped");
    assert!(
        with.len() <= 1 && with.len() < without.len(),
        "0.8 kg: {with:?} dropped with it, {without:?} without"
    );
    assert_eq!(drops(5.0, slip), carried, "5 kg: what the friction cannot hold falls");
}
