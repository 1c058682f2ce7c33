//! The expert's tests: situations with a known right answer on synthesised scenes.

use std::sync::Arc;

use super::*;
use crate::objects::ObjectSource;
use crate::robot::{IkOptions, READY};
use crate::scene::{Preset, synthesize};
use nalgebra::{Translation3, UnitQuaternion, Vector3};

/// An expert aiming at one grasp (the hand frame at the object origin, fingers closed to
/// 2 cm) with a human finger across the retreat `behind` metres behind the palm.
fn clearance_with_finger_at(behind: f64) -> f64 {
    let mut e = Expert::new(ExpertParams::default());
    let c = Candidate { pose: Pose::identity(), closed: Arc::new(robot::gripper_compound(0.01)) };
    e.grasps.candidates = vec![c.clone(), c];
    // A capsule along x, crossing the approach axis behind the hand.
    let a = Point3::new(-0.1, 0.0, -behind);
    let b = Point3::new(0.1, 0.0, -behind);
    e.shapes.hand_caps =
        vec![parry3d::shape::Capsule::new(crate::geometry::point(&a), crate::geometry::point(&b), 0.005)];
    // The goal straight behind: the retreat pulls the gripper along its -z.
    e.retreat_clearance(&e.grasps.candidates[0], &Pose::identity(), &Point3::new(0.0, 0.0, -1.0))
}

#[test]
fn retreat_clearance_is_how_far_the_gripper_goes_before_the_hand() {
    let check = ExpertParams::default().retreat_check;
    // Far away: clear for the whole check.
    assert_eq!(clearance_with_finger_at(0.5), check);
    // Moving the finger 3 cm nearer shortens the clearance by 3 cm (1 cm samples).
    let (near, far) = (clearance_with_finger_at(0.02), clearance_with_finger_at(0.05));
    assert!(near < far, "{near} {far}");
    assert!(((far - near) - 0.03).abs() <= 0.0101, "{near} {far}");
    // A finger across the palm at the grasp itself: no clearance at all.
    assert_eq!(clearance_with_finger_at(-0.03), 0.0);
}

#[test]
fn a_grasp_whose_approach_cannot_be_followed_is_given_up() {
    let (scene, mut e) = expert_on_a_scene();
    // The arm at its start, "on the approach" of grasp 0 placed 10 m ahead along the hand's
    // axis (a stand-off that long makes the whole line count): no step of it is reachable.
    e.params.standoff = 20.0;
    let q = robot::READY;
    let ee = robot::fk_link(&q, robot::Link::Hand, FINGER_MAX);
    let grasp = ee * Pose::translation(0.0, 0.0, 10.0);
    let target = grasp * e.grasps.candidates[0].pose.inverse();
    e.state.grasp = Some(0);
    let p = privileged(&scene, 0.0, true);
    assert_eq!(e.approach_path(&q, &p, &target, 0, 10.0).len(), 1, "the approach is out of reach");
    // Without giving it up, every plan would be this same one-point approach.
    let first = e.plan(&q, &p, &target, false);
    assert_ne!(first, Planned::Approach);
    assert_eq!(e.state.blocked, vec![0]);
    assert_ne!(e.plan(&q, &p, &target, false), Planned::Approach);
    assert_eq!(e.state.blocked, vec![0], "blocked once");
    // A new episode starts with every grasp available again.
    e.reset(&scene);
    assert!(e.state.blocked.is_empty());
}

#[test]
fn each_grasp_is_a_candidate_in_both_orientations() {
    let (_, e) = expert_on_a_scene();
    assert!(e.grasps.candidates.len() >= 2 && e.grasps.candidates.len().is_multiple_of(2));
    for pair in e.grasps.candidates.chunks(2) {
        let (a, b) = (&pair[0].pose, &pair[1].pose);
        assert!((a.translation.vector - b.translation.vector).norm() < 1e-12);
        // Half a turn about the approach axis: same z, opposite closing direction.
        let (za, zb) = (a.rotation * Vector3::z(), b.rotation * Vector3::z());
        let (ya, yb) = (a.rotation * Vector3::y(), b.rotation * Vector3::y());
        assert!((za - zb).norm() < 1e-9);
        assert!((ya + yb).norm() < 1e-9);
    }
}

/// A moving t0 scene and a default expert reset on it.
fn expert_on_a_scene() -> (Scene, Expert) {
    let preset = Preset::by_name("t0").unwrap();
    let scene = synthesize(&preset, 40, &ObjectSource::Procedural).unwrap();
    let mut e = Expert::new(ExpertParams::default());
    e.reset(&scene);
    (scene, e)
}

/// What the expert is told at motion time `tau`, with the object on its script.
fn privileged(scene: &Scene, tau: f64, stopped: bool) -> Privileged<'_> {
    Privileged {
        scene,
        object_pose: scene.object_pose(tau),
        hand_pose: scene.hand_pose_for(&scene.object_pose(tau)),
        motion_time: tau,
        human_stopped: stopped,
        base: Pose::identity(),
        goal: Point3::new(0.61, -0.2, 1.25),
        goal_radius: 0.15,
        retreat_step: 0.03,
    }
}

/// As `privileged`, with the robot's real base.
fn on_the_base(scene: &Scene, tau: f64, stopped: bool) -> Privileged<'_> {
    Privileged { base: robot::base_pose(), ..privileged(scene, tau, stopped) }
}

#[test]
fn at_rest_with_no_clear_retreat_the_reserve_grasps_whose_retreat_clears_join() {
    let (scene, mut e) = expert_on_a_scene();
    let closed = Arc::new(robot::gripper_compound(0.01));
    let at = |pose: Pose| Candidate { pose, closed: closed.clone() };
    // Grasp A at the object's origin; a finger 5 cm along its retreat, across it.
    let p = privileged(&scene, 1.0, true);
    let target = p.object_pose;
    let dir = target.rotation.inverse() * (p.goal.coords - target.translation.vector).normalize();
    let across = dir.cross(&Vector3::x()).normalize();
    let aside = dir.cross(&across).normalize();
    let (a, b) = (Point3::from(dir * 0.05 - across * 0.1), Point3::from(dir * 0.05 + across * 0.1));
    let finger = parry3d::shape::Capsule::new(crate::geometry::point(&a), crate::geometry::point(&b), 0.005);
    // In reserve: B, 30 cm aside (its retreat misses the finger), and A again.
    let b_pose = Pose::translation(aside.x * 0.3, aside.y * 0.3, aside.z * 0.3);
    let setup = |e: &mut Expert| {
        e.grasps.candidates = vec![at(Pose::identity()), at(Pose::identity())];
        e.grasps.reserve = vec![at(b_pose), at(b_pose), at(Pose::identity()), at(Pose::identity())];
        e.shapes.hand_caps = vec![finger];
    };
    setup(&mut e);
    let check = e.params.retreat_check;
    assert!(e.retreat_clearance(&e.grasps.candidates[0], &target, &p.goal) < check);
    assert!(e.retreat_clearance(&e.grasps.reserve[0], &target, &p.goal) >= check);
    // While the human still moves the object may yet come to a clear pose: nothing joins.
    e.draw_on_reserve(&privileged(&scene, 1.0, false), &target);
    assert_eq!((e.grasps.candidates.len(), e.grasps.reserve.len()), (2, 4));
    // At rest: B joins in both orientations, A's second copy does not (it is kept aside);
    // the reserve is spent.
    e.draw_on_reserve(&p, &target);
    assert_eq!(e.grasps.candidates.len(), 4);
    assert!(e.grasps.candidates[2..].iter().all(|c| c.pose == b_pose));
    assert!(e.grasps.reserve.is_empty());
    assert!(e.grasps.leftover.len() == 2 && e.grasps.leftover.iter().all(|c| c.pose == Pose::identity()));
    // Where a candidate's retreat already clears, the reserve stays out.
    setup(&mut e);
    e.shapes.hand_caps.clear();
    e.draw_on_reserve(&p, &target);
    assert_eq!((e.grasps.candidates.len(), e.grasps.reserve.len()), (2, 4));
}

#[test]
fn where_no_candidate_ever_clears_the_reserve_joins_from_the_start() {
    let (scene, mut e) = expert_on_a_scene();
    let closed = Arc::new(robot::gripper_compound(0.01));
    let at = |pose: Pose| Candidate { pose, closed: closed.clone() };
    // Grasp A at the object's origin inside a fat capsule of the hand (no retreat from it
    // clears, whatever the object's pose); B a metre off, beyond the retreat check's reach.
    let (lo, hi) = (Point3::new(0.0, 0.0, -0.05), Point3::new(0.0, 0.0, 0.05));
    let fist = parry3d::shape::Capsule::new(crate::geometry::point(&lo), crate::geometry::point(&hi), 0.2);
    let b_pose = Pose::translation(1.0, 0.0, 0.0);
    let setup = |e: &mut Expert, reserve: Vec<Candidate>| {
        e.grasps.candidates = vec![at(Pose::identity()), at(Pose::identity())];
        e.grasps.reserve = reserve;
        e.shapes.hand_caps = vec![fist];
        e.state.clear_at.clear();
    };
    let p = privileged(&scene, 0.0, false);
    // (B is out of the arm's reach: whether windows count reach is another test's.)
    e.params.ablations.reachable_windows = false;
    setup(&mut e, vec![at(b_pose), at(b_pose)]);
    e.foresee_clear_windows(&p);
    assert_eq!(e.grasps.candidates.len(), 4, "B joins");
    assert!(e.grasps.reserve.is_empty());
    assert!(!e.state.clear_at.is_empty() && e.state.clear_at.iter().all(|c| *c), "B clears all along");
    // A reserve that clears nowhere either stays in reserve, and nothing is clear.
    setup(&mut e, vec![at(Pose::identity()), at(Pose::identity())]);
    e.foresee_clear_windows(&p);
    assert_eq!((e.grasps.candidates.len(), e.grasps.reserve.len()), (2, 2));
    assert!(e.state.clear_at.iter().all(|c| !*c));
    // Where a candidate clears somewhere, the reserve stays out.
    setup(&mut e, vec![at(b_pose), at(b_pose)]);
    e.shapes.hand_caps.clear();
    e.foresee_clear_windows(&p);
    assert_eq!((e.grasps.candidates.len(), e.grasps.reserve.len()), (2, 2));
    assert!(e.state.clear_at.iter().all(|c| *c));
}

#[test]
fn at_rest_with_no_candidate_in_reach_the_grasps_held_back_join() {
    let (scene, mut e) = expert_on_a_scene();
    let p = on_the_base(&scene, 1.0, true);
    let target = p.object_pose;
    let q = robot::READY;
    // The scene's candidates reach the object from the arm's start.
    assert_eq!(e.plan(&q, &p, &target, false), Planned::Optimised);
    // Now held back, with the only candidate a grasp 10 m off the object, out of reach.
    let held = std::mem::take(&mut e.grasps.candidates);
    let (n, closed) = (held.len(), held[0].closed.clone());
    let far = Candidate { pose: Pose::translation(10.0, 0.0, 0.0), closed };
    let setup = |e: &mut Expert| {
        e.grasps.candidates = vec![far.clone(), far.clone()];
        (e.grasps.reserve, e.grasps.leftover) = (held[..n / 2].to_vec(), held[n / 2..].to_vec());
        (e.state.grasp, e.state.blocked) = (None, Vec::new());
    };
    // While the human moves, the object may yet come within reach: nothing joins.
    setup(&mut e);
    let moving = on_the_base(&scene, 1.0, false);
    assert_eq!(e.plan(&q, &moving, &target, false), Planned::Failed);
    assert_eq!((e.grasps.candidates.len(), e.grasps.reserve.len() + e.grasps.leftover.len()), (2, n));
    // At rest: the reserve and the leftovers join, and the plan ends on one of them (the
    // reserve's grasps whose retreat clears would join first: here without them).
    e.params.ablations.reachable_clear_reserve = false;
    assert_eq!(e.plan(&q, &p, &target, false), Planned::Optimised);
    assert_eq!(e.grasps.candidates.len(), 2 + n);
    assert!(e.grasps.reserve.is_empty() && e.grasps.leftover.is_empty());
    assert!(e.state.grasp.is_some_and(|g| g >= 2), "{:?}", e.state.grasp);
    // With nothing held back, a plan with no goal in reach still fails.
    e.grasps.candidates.truncate(2);
    e.state.grasp = None;
    assert_eq!(e.plan(&q, &p, &target, false), Planned::Failed);
}

#[test]
fn at_rest_a_reserve_grasp_whose_retreat_clears_beats_a_blocked_candidate_in_reach() {
    let (scene, mut e) = expert_on_a_scene();
    let p = on_the_base(&scene, 1.0, true);
    let target = p.object_pose;
    let q = robot::READY;
    let held = e.grasps.candidates.clone();
    let closed = held[0].closed.clone();
    let far = Candidate { pose: Pose::translation(10.0, 0.0, 0.0), closed };
    let reaches =
        |e: &Expert, i: usize| e.stand_off_ik(&q, &p, &target, i, e.params.standoff, false).is_some();
    // A: a candidate pair in reach, with a finger 6 cm along its retreat, across it.
    let a = (0..held.len()).step_by(2).find(|&i| reaches(&e, i)).expect("a grasp in reach");
    let dir = target.rotation.inverse() * (p.goal.coords - target.translation.vector).normalize();
    let across = dir.cross(&Vector3::x()).normalize();
    let at = held[a].pose.translation.vector + dir * 0.06;
    let (lo, hi) = (Point3::from(at - across * 0.03), Point3::from(at + across * 0.03));
    let finger =
        parry3d::shape::Capsule::new(crate::geometry::point(&lo), crate::geometry::point(&hi), 0.005);
    e.shapes.hand_caps = vec![finger];
    let check = e.params.retreat_check;
    assert!(e.retreat_clearance(&held[a], &target, &p.goal) < check);
    // B: another pair of the scene's in reach whose retreat misses the finger.
    let b = (0..held.len())
        .step_by(2)
        .find(|&i| i != a && e.retreat_clearance(&held[i], &target, &p.goal) >= check && reaches(&e, i))
        .expect("a grasp in reach whose retreat clears");
    let setup = |e: &mut Expert| {
        // The only candidate whose retreat clears is 10 m away, out of reach.
        e.grasps.candidates = vec![far.clone(), far.clone(), held[a].clone(), held[a + 1].clone()];
        e.grasps.reserve = vec![held[b].clone(), held[b + 1].clone()];
        e.grasps.leftover.clear();
        (e.state.grasp, e.state.blocked) = (None, Vec::new());
    };
    setup(&mut e);
    assert_eq!(e.plan(&q, &p, &target, false), Planned::Optimised);
    let chosen = e.current_grasp().expect("a grasp");
    assert!(chosen == held[b].pose || chosen == held[b + 1].pose, "the reserve's B, not A: {chosen:?}");
    assert!(e.grasps.reserve.is_empty());
    // Without the mechanism the reserve stays out (a candidate clears) and the plan ends on A.
    e.params.ablations.reachable_clear_reserve = false;
    setup(&mut e);
    assert_eq!(e.plan(&q, &p, &target, false), Planned::Optimised);
    let chosen = e.current_grasp().expect("a grasp");
    assert!(chosen == held[a].pose || chosen == held[a + 1].pose, "A: {chosen:?}");
    assert_eq!(e.grasps.reserve.len(), 2);
}

#[test]
fn clear_windows_count_only_grasps_in_reach() {
    let (scene, mut e) = expert_on_a_scene();
    let p = on_the_base(&scene, 0.0, false);
    let held = e.grasps.candidates.clone();
    let far = Candidate { pose: Pose::translation(10.0, 0.0, 0.0), closed: held[0].closed.clone() };
    let windows = |e: &mut Expert, candidates: Vec<Candidate>| {
        e.grasps.candidates = candidates;
        e.grasps.reserve.clear();
        e.shapes.hand_caps.clear();
        e.state.clear_at.clear();
        e.foresee_clear_windows(&p);
        e.state.clear_at.iter().filter(|c| **c).count()
    };
    // With no hand to run into, every retreat clears; a grasp 10 m off is never in reach.
    let n = windows(&mut e, held.clone());
    assert!(n > 0, "the scene's grasps are in reach somewhere along the motion");
    assert_eq!(windows(&mut e, vec![far.clone(), far.clone()]), 0);
    let mut both = vec![far.clone(), far.clone()];
    both.extend(held.iter().cloned());
    assert_eq!(windows(&mut e, both), n);
    // Without the mechanism, the grasp out of reach counts.
    e.params.ablations.reachable_windows = false;
    let all = windows(&mut e, vec![far.clone(), far]);
    assert!(all > 0 && all == e.state.clear_at.len());
}

/// A hand pose `d` metres straight out from the base (and 30 cm up), approaching towards
/// the base: its stand-off lies further out than the grasp.
fn towards_the_base(base: &Pose, d: f64) -> Pose {
    let out = base.rotation * Vector3::x();
    let c = base.translation.vector + out * d + Vector3::new(0.0, 0.0, 0.3);
    Pose::from_parts(Translation3::from(c), crate::math::rotation_from_zy(&-out, &Vector3::z()))
}

/// The IK of world pose `pose` for a robot based at `base`, from the ready configuration.
fn reach_from_ready(base: &Pose, pose: &Pose) -> robot::IkSolution {
    robot::solve_ik(&(base.inverse() * pose), &READY, &IkOptions::default())
}

/// The reach along the line of poses `grasp_at(d)`, d from 0.3 to 1.5 m (bisection to a
/// millimetre): the last d whose pose has an IK.
fn reach_along(base: &Pose, grasp_at: impl Fn(f64) -> Pose) -> f64 {
    let reaches = |d: f64| reach_from_ready(base, &grasp_at(d)).converged;
    let (mut lo, mut hi) = (0.3, 1.5);
    assert!(reaches(lo) && !reaches(hi));
    while hi - lo > 1e-3 {
        let mid = 0.5 * (lo + hi);
        if reaches(mid) { lo = mid } else { hi = mid }
    }
    lo
}

/// The expert with one grasp (the object frame itself, in both orientations), nothing held
/// back and no hand in the way.
fn with_one_grasp(e: &mut Expert) {
    let c = Candidate { pose: Pose::identity(), closed: Arc::new(robot::gripper_compound(0.01)) };
    (e.grasps.candidates, e.grasps.reserve, e.grasps.leftover) = (vec![c.clone(), c], Vec::new(), Vec::new());
    e.shapes.remove_hand();
    e.state.blocked.clear();
}

#[test]
fn the_retreat_is_checked_against_the_hand_where_it_is_not_where_the_scene_put_it() {
    let (scene, mut e) = expert_on_a_scene();
    let cloud = crate::camera::PointCloud::default();
    let check = e.params.retreat_check;
    let p = on_the_base(&scene, 1.0, true);
    let (goal, object) = (p.goal, p.object_pose);
    // A candidate whose retreat clears the hand as the scene holds it.
    let c = e
        .grasps
        .candidates
        .iter()
        .find(|c| e.retreat_clearance(c, &object, &goal) >= check)
        .expect("a clear candidate")
        .clone();
    // The hand moved (the object off its script in the human's grip) so that one of its
    // capsules lies across that retreat 0.1 m out.
    let grasp = object * c.pose;
    let dir = (goal.coords - grasp.translation.vector).normalize();
    let across = grasp.translation.vector + dir * 0.1;
    let cap = scene.hand.capsules()[0];
    let mid = p.hand_pose * nalgebra::center(&cap.a, &cap.b);
    let moved =
        Pose::from_parts(Translation3::from(across - mid.coords), UnitQuaternion::identity()) * p.hand_pose;
    let ee = object * Pose::translation(0.0, 0.0, -0.3);
    e.act(&observed(0, ee, &cloud, Some(on_the_base(&scene, 1.0, true))));
    assert_eq!(e.retreat_clearance(&c, &object, &goal), check, "the hand where the scene holds it");
    let p = Privileged { hand_pose: moved, ..on_the_base(&scene, 1.0, true) };
    e.act(&observed(1, ee, &cloud, Some(p)));
    let seen = e.retreat_clearance(&c, &object, &goal);
    assert!(seen <= 0.1, "the hand moved across the retreat: clearance {seen}");
}

#[test]
fn the_grasp_being_approached_is_kept_where_only_its_stand_off_has_moved_out_of_reach() {
    let (scene, mut e) = expert_on_a_scene();
    let p = on_the_base(&scene, 1.0, true);
    let base = p.base;
    let grasp_at = |d: f64| towards_the_base(&base, d);
    let reaches = |pose: &Pose| reach_from_ready(&base, pose);
    let lo = reach_along(&base, grasp_at);
    let standoff = e.params.standoff;
    // The last plan was made with the object 5 cm nearer, its stand-off then in reach; the
    // object has since moved out, and the stand-off with it, beyond the reach.
    let before = grasp_at(lo - 0.06 - 0.05) * Pose::translation(0.0, 0.0, -standoff);
    let goal = reaches(&before);
    assert!(goal.converged);
    let target = grasp_at(lo - 0.06);
    assert!(!reaches(&(target * Pose::translation(0.0, 0.0, -standoff))).converged);
    let setup = |e: &mut Expert, current: bool| {
        with_one_grasp(e);
        e.state.grasp = current.then_some(0);
        e.state.goal_q = Some(goal.q);
    };
    // Not the grasp being approached: no goal in reach, no plan.
    setup(&mut e, false);
    assert_eq!(e.plan(&READY, &p, &target, false), Planned::Failed);
    // The grasp being approached: kept, with a stand-off of half the distance, from which
    // the straight approach ends on the grasp.
    setup(&mut e, true);
    assert_eq!(e.plan(&READY, &p, &target, false), Planned::Optimised);
    assert_eq!(e.state.grasp, Some(0));
    let at = |q: &Joints| base * robot::fk_link(q, robot::Link::Hand, FINGER_MAX);
    let aimed = at(&e.state.goal_q.unwrap());
    let half = target * Pose::translation(0.0, 0.0, -standoff / 2.0);
    assert!((aimed.translation.vector - half.translation.vector).norm() < 1e-4, "{aimed:?}");
    let last: Joints = e.state.plan.last().unwrap()[..7].try_into().unwrap();
    let end = at(&last);
    assert!((end.translation.vector - target.translation.vector).norm() < 1e-3, "{end:?}");
    assert!(end.rotation.angle_to(&target.rotation) < 1e-3);
}

#[test]
fn a_stand_off_in_reach_is_no_goal_where_its_grasp_is_out_of_reach() {
    let (scene, mut e) = expert_on_a_scene();
    let p = on_the_base(&scene, 1.0, true);
    let base = p.base;
    // Hand poses straight out from the base (30 cm up), approaching away from it and a little
    // down: the stand-off lies nearer the base than the grasp. (Level, at that height, the
    // wrist passes the shoulder's singular line.)
    let grasp_at = |d: f64| {
        let out = base.rotation * Vector3::x();
        let c = base.translation.vector + out * d + Vector3::new(0.0, 0.0, 0.3);
        let approach = out * 0.3f64.cos() - Vector3::z() * 0.3f64.sin();
        Pose::from_parts(
            Translation3::from(c),
            crate::math::rotation_from_zy(&approach, &(base.rotation * Vector3::y())),
        )
    };
    let reaches = |pose: &Pose| reach_from_ready(&base, pose).converged;
    // Where the plan's last waypoint puts the hand.
    let plan_end = |e: &Expert| {
        let last: Joints = e.state.plan.last().unwrap()[..7].try_into().unwrap();
        base * robot::fk_link(&last, robot::Link::Hand, FINGER_MAX)
    };
    let lo = reach_along(&base, grasp_at);
    // The grasp 2 cm beyond the reach, its stand-off 6 cm inside it.
    let standoff = e.params.standoff;
    let target = grasp_at(lo + 0.02);
    assert!(!reaches(&target));
    assert!(reaches(&(target * Pose::translation(0.0, 0.0, -standoff))));
    // Without the check the stand-off is a goal, and the plan ends short of the grasp.
    with_one_grasp(&mut e);
    e.params.ablations.reach_check = false;
    assert_eq!(e.plan(&READY, &p, &target, false), Planned::Optimised);
    let end = plan_end(&e);
    assert!((end.translation.vector - target.translation.vector).norm() > 0.01, "{end:?}");
    // With it the grasp is no goal: no plan rather than one onto a dead end.
    with_one_grasp(&mut e);
    e.params.ablations.reach_check = true;
    e.state.grasp = None;
    assert_eq!(e.plan(&READY, &p, &target, false), Planned::Failed);
    // 10 cm further in, the same grasp plans with the check, and the plan ends on it.
    let inside = grasp_at(lo - 0.1);
    with_one_grasp(&mut e);
    assert_eq!(e.plan(&READY, &p, &inside, false), Planned::Optimised);
    let end = plan_end(&e);
    assert!((end.translation.vector - inside.translation.vector).norm() < 1e-3, "{end:?}");
}

#[test]
fn grasps_whose_retreat_clears_the_hand_by_the_robust_margin_come_first() {
    let (scene, mut e) = expert_on_a_scene();
    let mut p = on_the_base(&scene, 1.0, false);
    let target = towards_the_base(&p.base, 0.45);
    // Grasps A on the object frame and B 6 cm to its side; a finger (not in the optimiser's
    // obstacles) beside the start of one's retreat, on the side away from the other.
    let closed = Arc::new(robot::gripper_compound(0.01));
    let at = |pose: Pose| Candidate { pose, closed: closed.clone() };
    let xs = [0.0, -0.06];
    let dir = target.rotation.inverse() * (p.goal.coords - target.translation.vector).normalize();
    let finger_at = |x: f64| {
        let a = Point3::new(x, 0.0, 0.0) - dir * 0.05;
        let b = a + dir * 0.15;
        parry3d::shape::Capsule::new(crate::geometry::point(&a), crate::geometry::point(&b), 0.005)
    };
    // The finger `s` beside grasp `g`, outwards; the robust capsules `margin` fatter.
    let beside = |g: usize, s: f64| if g == 0 { xs[0] + s } else { xs[1] - s };
    let check = e.params.retreat_check;
    let setup = |e: &mut Expert, g: usize, s: f64, margin: f64| {
        with_one_grasp(e);
        let pair = |x: &f64| [at(Pose::translation(*x, 0.0, 0.0)), at(Pose::translation(*x, 0.0, 0.0))];
        e.grasps.candidates = xs.iter().flat_map(pair).collect();
        e.params.robust_margin = margin;
        let (f, mut fat) = (finger_at(beside(g, s)), finger_at(beside(g, s)));
        fat.radius += margin as f32;
        (e.shapes.hand_caps, e.shapes.robust_caps) = (vec![f], vec![fat]);
    };
    // As near as the finger may be for A's retreat to clear it: bisected to a tenth of a
    // millimetre, then 2 mm further out.
    let clears = |e: &mut Expert, s: f64| {
        setup(e, 0, s, 0.0);
        e.retreat_clearance(&e.grasps.candidates[0], &target, &p.goal) >= check
    };
    let (mut lo, mut hi) = (0.0, 0.2);
    assert!(!clears(&mut e, lo) && clears(&mut e, hi));
    while hi - lo > 1e-4 {
        let mid = 0.5 * (lo + hi);
        if clears(&mut e, mid) { hi = mid } else { lo = mid }
    }
    let s = hi + 0.002;
    let chosen = |e: &mut Expert, p: &Privileged, g: usize, margin: f64| {
        setup(e, g, s, margin);
        for c in [0, 2] {
            assert!(e.retreat_clearance(&e.grasps.candidates[c], &target, &p.goal) >= check, "{g} {c}");
        }
        assert_eq!(e.plan(&READY, p, &target, false), Planned::Optimised);
        e.state.grasp.map(|c| c / 2).expect("a grasp")
    };
    // While the human moves: without the margin the finger changes nothing (both retreats
    // clear); with 5 mm the grasp away from it is taken, whichever side it is on; with 1 mm
    // (both clear by 2) the choice is again the one without the margin.
    let free = chosen(&mut e, &p, 0, 0.0);
    assert_eq!(chosen(&mut e, &p, 1, 0.0), free);
    assert_eq!(chosen(&mut e, &p, 0, 0.005), 1);
    assert_eq!(chosen(&mut e, &p, 1, 0.005), 0);
    assert_eq!(chosen(&mut e, &p, 1 - free, 0.001), free);
    assert_eq!(chosen(&mut e, &p, free, 0.001), free);
    // With the human at rest the margin is not asked for.
    p.human_stopped = true;
    assert_eq!(chosen(&mut e, &p, free, 0.005), free);
}

#[test]
fn the_grasp_being_approached_is_solved_from_the_goal_its_plan_was_made_towards() {
    let (scene, mut e) = expert_on_a_scene();
    let p = on_the_base(&scene, 1.0, true);
    let base = p.base;
    let standoff = Pose::translation(0.0, 0.0, -e.params.standoff);
    // A grasp in easy reach, its stand-off solved on another branch of the redundant arm
    // than the one a solve from the ready configuration finds.
    let target = towards_the_base(&base, 0.5);
    let pre = base.inverse() * (target * standoff);
    let mut seed = READY;
    (seed[0], seed[2]) = (seed[0] + 0.8, seed[2] - 0.8);
    let other = robot::solve_ik(&pre, &seed, &IkOptions { restarts: 0, ..Default::default() });
    let usual = robot::solve_ik(&pre, &READY, &IkOptions { restarts: 0, ..Default::default() });
    assert!(other.converged && usual.converged);
    assert!(robot::joint_distance(&other.q, &usual.q) > 1.0);
    with_one_grasp(&mut e);
    // The last plan went towards the other branch; the object has moved a centimetre since.
    let (g, back) = (0, e.params.standoff);
    e.state.goal_q = Some(other.q);
    let moved = Pose::translation(0.0, 0.01, 0.0) * target;
    e.state.grasp = Some(g);
    let (kept, b) = e.stand_off_ik(&READY, &p, &moved, g, back, false).unwrap();
    assert_eq!(b, back);
    assert!(robot::joint_distance(&kept, &other.q) < 0.3, "{kept:?}");
    // Another grasp is solved from the arm's configuration.
    e.state.grasp = None;
    let (fresh, _) = e.stand_off_ik(&READY, &p, &moved, g, back, false).unwrap();
    assert!(robot::joint_distance(&fresh, &other.q) > 1.0, "{fresh:?}");
}

#[test]
fn the_stop_is_predicted_where_the_plan_brings_the_tip_to_the_moving_object() {
    let (scene, mut e) = expert_on_a_scene();
    let p = on_the_base(&scene, 0.0, false);
    let nine = |q: Joints| std::array::from_fn(|i| if i < 7 { q[i] } else { FINGER_MAX });
    // The arm standing at its start: the object never comes near the tip.
    let k = 8;
    e.state.plan = vec![nine(robot::READY); k + 4];
    e.state.cursor = 0;
    assert_eq!(e.predicted_stop(&p), None);
    // Waypoint k puts the tip on the object's centre as the script has it k steps ahead.
    let object = scene.object_pose(k as f64 * STEP_DT).translation.vector;
    let ready = robot::fk_link(&robot::READY, robot::Link::Hand, FINGER_MAX);
    let hand = p.base.rotation * ready.rotation;
    let hand =
        Pose::from_parts(Translation3::from(object - hand * Vector3::new(0.0, 0.0, robot::TIP_OFFSET)), hand);
    let s = robot::solve_ik(&(p.base.inverse() * hand), &robot::READY, &IkOptions::default());
    assert!(s.converged);
    e.state.plan[k] = nine(s.q);
    assert_eq!(e.predicted_stop(&p), Some(k as f64 * STEP_DT));
    // Counted from the cursor: two waypoints further on, two steps sooner.
    e.state.cursor = 2;
    assert_eq!(e.predicted_stop(&p), Some((k - 2) as f64 * STEP_DT));
}

#[test]
fn a_plan_that_stops_nobody_is_remade_towards_where_it_ends() {
    let (scene, mut e) = expert_on_a_scene();
    e.state.clear_at = vec![true; 200];
    e.params.stop_refinements = 1;
    let p = on_the_base(&scene, 0.0, false);
    let q = robot::READY;
    let aimed = e.params.period as f64 * STEP_DT;
    let target = e.scripted_ahead(&p, aimed);
    let same = |a: &Pose, b: &Pose| (a.translation.vector - b.translation.vector).norm() < 1e-9;
    // A plan of `n` waypoints standing at the start: it stops nobody on its way.
    let refined = |e: &mut Expert, n: usize| {
        e.state.plan = vec![std::array::from_fn(|i| if i < 7 { q[i] } else { FINGER_MAX }); n];
        e.state.cursor = 0;
        assert_eq!(e.predicted_stop(&p), None);
        let end = e.plan_end(&p);
        (end, e.refine_towards_stop(&q, &p, (Planned::Optimised, target), aimed))
    };
    // 20 steps long, so ending after the aim: remade towards the pose where it ends.
    let (end, (planned, t)) = refined(&mut e, 21);
    let expected = next_after(&e.state.landmarks, 0.0).map_or(20.0 * STEP_DT, |l| l.min(20.0 * STEP_DT));
    assert!((end - expected).abs() < 1e-9 && end > aimed + STEP_DT);
    assert_ne!(planned, Planned::Failed);
    assert!(same(&t, &e.scripted_ahead(&p, end)) && !same(&t, &target));
    // Ending by the aim: left as it is.
    let (_, (_, t)) = refined(&mut e, 6);
    assert!(same(&t, &target));
    // Turned off.
    e.params.ablations.refine_to_arrival = false;
    let (_, (_, t)) = refined(&mut e, 21);
    assert!(same(&t, &target));
}

#[test]
fn a_plan_with_far_to_go_aims_further_ahead_up_to_the_landmark() {
    let (scene, mut e) = expert_on_a_scene();
    e.state.clear_at = vec![true; 200];
    // (The fallback when the intercept finds no moment.)
    e.params.intercept = 0.0;
    let aim = |e: &Expert, tau: f64| e.target(&READY, &privileged(&scene, tau, false)).1.expect("ahead");
    let p = e.params.period as f64 * STEP_DT;
    // A moment whose next landmark lies more than 20 steps ahead.
    let tau = (0..100)
        .map(|k| k as f64 * STEP_DT)
        .find(|t| next_after(&e.state.landmarks, *t).is_none_or(|l| l > t + 21.0 * STEP_DT))
        .expect("a long segment");
    let landmark = next_after(&e.state.landmarks, tau).unwrap_or(f64::INFINITY);
    // No plan: P steps ahead, as the paper states.
    assert!((aim(&e, tau) - (tau + p)).abs() < 1e-9);
    // 40 steps left on the plan: half of them ahead (more than P).
    e.state.plan = vec![[0.0; 9]; 41];
    assert!((aim(&e, tau) - (tau + 20.0 * STEP_DT)).abs() < 1e-9);
    // Four steps left: P again.
    e.state.cursor = 36;
    assert!((aim(&e, tau) - (tau + p)).abs() < 1e-9);
    // Never beyond the next landmark.
    e.state.cursor = 0;
    e.state.plan = vec![[0.0; 9]; 400];
    assert!((aim(&e, tau) - landmark.min(scene.trajectory.duration())).abs() < 1e-9);
    // Turned off.
    e.params.reach_ahead = 0.0;
    assert!((aim(&e, tau) - (tau + p)).abs() < 1e-9);
}

#[test]
fn the_expert_aims_at_the_earliest_clear_moment_the_arm_can_reach() {
    let (scene, mut e) = expert_on_a_scene();
    let p = Privileged { base: robot::base_pose(), ..privileged(&scene, 0.0, false) };
    let n = (scene.trajectory.duration() / STEP_DT).ceil() as usize + 1;
    let ahead = e.params.period as f64 * STEP_DT;
    e.state.clear_at = vec![true; n];
    let soon = e.intercept(&READY, &p).expect("a moment the arm can make");
    assert!(soon >= ahead - 1e-9);
    // Counting the arm slower never brings the moment forward.
    e.params.intercept = 3.0;
    assert!(e.intercept(&READY, &p).is_none_or(|t| t >= soon - 1e-9));
    e.params.intercept = 1e6;
    assert_eq!(e.intercept(&READY, &p), None);
    // Missing every moment by far: none, unless any near miss will do.
    e.params.near_miss = f64::INFINITY;
    assert!(e.intercept(&READY, &p).is_some_and(|t| t >= ahead - 1e-9));
    e.params.near_miss = 3.0;
    // Only clear moments: nothing clear before step 30.
    e.params.intercept = 0.7;
    e.state.clear_at = (0..n).map(|k| k >= 30).collect();
    assert!(e.intercept(&READY, &p).is_some_and(|t| t >= 30.0 * STEP_DT - 1e-9));
    // The arm already at a grasp's stand-off where the object will be P steps ahead: then.
    e.state.clear_at = vec![true; n];
    let standoff = Pose::translation(0.0, 0.0, -e.params.standoff);
    let at_standoff = |c: &Candidate| {
        let pre = p.base.inverse() * (scene.object_pose(ahead) * c.pose * standoff);
        Some(robot::solve_ik(&pre, &READY, &IkOptions::default())).filter(|s| s.converged)
    };
    let g = e.grasps.candidates.iter().position(|c| at_standoff(c).is_some()).expect("a reachable grasp");
    let s = at_standoff(&e.grasps.candidates[g]).unwrap();
    // (That grasp the only candidate, so the nearest.)
    e.grasps.candidates = vec![e.grasps.candidates[g].clone()];
    assert!((e.intercept(&s.q, &p).expect("in reach") - ahead).abs() < 1e-9);
    // Turned off: the landmark target.
    e.params.intercept = 0.0;
    assert_eq!(e.intercept(&s.q, &p), None);
}

#[test]
fn the_foresighted_target_skips_moments_where_no_retreat_clears() {
    let (scene, mut e) = expert_on_a_scene();
    e.params.intercept = 0.0;
    let at = |pose: Pose, t: f64| (pose.translation.vector - scene.object_pose(t).translation.vector).norm();
    let ahead = e.params.period as f64 * STEP_DT;
    let first = e.state.landmarks[0].min(ahead);
    // Every moment clear: the landmark planner's own target.
    e.state.clear_at = vec![true; 100];
    assert!(at(e.target(&READY, &privileged(&scene, 0.0, false)).0, first) < 1e-9);
    assert_eq!(e.target(&READY, &privileged(&scene, 0.0, false)).1, Some(first));
    // A stopped human: the pose where the object is, at no moment ahead.
    assert_eq!(e.target(&READY, &privileged(&scene, 1.0, true)).1, None);
    // Nothing clear before step 12: the first clear moment instead.
    e.state.clear_at = (0..100).map(|k| k >= 12).collect();
    assert!(at(e.target(&READY, &privileged(&scene, 0.0, false)).0, 12.0 * STEP_DT) < 1e-9);
    // Nothing clear at all: the landmark planner's target again.
    e.state.clear_at = vec![false; 100];
    assert!(at(e.target(&READY, &privileged(&scene, 0.0, false)).0, first) < 1e-9);
}

#[test]
fn where_the_object_comes_to_rest_unclear_the_expert_meets_it_late_in_a_clear_window() {
    let (scene, mut e) = expert_on_a_scene();
    let at = |pose: Pose, t: f64| (pose.translation.vector - scene.object_pose(t).translation.vector).norm();
    let target =
        |e: &Expert, step: usize| e.target(&READY, &privileged(&scene, step as f64 * STEP_DT, false)).0;
    let m = e.params.window_margin;
    assert!(m > 0);
    // Clear in steps 10..=30 only, so not where the motion ends.
    e.state.clear_at = (0..100).map(|k| (10..=30).contains(&k)).collect();
    assert!(at(target(&e, 0), (30 - m) as f64 * STEP_DT) < 1e-9);
    assert!(at(target(&e, 20), (30 - m) as f64 * STEP_DT) < 1e-9);
    // Inside the margin: where the object is now.
    assert!(at(target(&e, 30), 30.0 * STEP_DT) < 1e-9);
    // Past the window: the landmark target as before.
    let t = e.params.period as f64 * STEP_DT + 40.0 * STEP_DT;
    let first = next_after(&e.state.landmarks, 40.0 * STEP_DT).map_or(t, |l| l.min(t));
    assert!(at(target(&e, 40), first) < 1e-9);
    // Clear where it ends: the first clear moment, as before.
    e.state.clear_at = (0..100).map(|k| k >= 10).collect();
    assert!(at(target(&e, 0), 10.0 * STEP_DT) < 1e-9);
    // Turned off.
    e.params.window_margin = 0;
    e.state.clear_at = (0..100).map(|k| (10..=30).contains(&k)).collect();
    assert!(at(target(&e, 0), 10.0 * STEP_DT) < 1e-9);
}

/// What the expert observes at action step `step` with the arm at `READY`, fingers open,
/// and `panda_hand` at `ee` (the tests place the base or the object around it).
fn observed<'a>(
    step: u32,
    ee: Pose,
    cloud: &'a crate::camera::PointCloud,
    privileged: Option<Privileged<'a>>,
) -> Observation<'a> {
    let q = robot::READY;
    let joints = [q[0], q[1], q[2], q[3], q[4], q[5], q[6], FINGER_MAX, FINGER_MAX];
    Observation { time: 0.0, frame: 0, step, joints, ee_pose: ee, cloud, privileged }
}

/// The expert's lunge (the tip's step in the world, the tip's distance from the object's
/// centre before and after it, and the hand's turn in radians) with the arm at READY on a
/// base placed so that the gripper tip sits at `tip` (world, from the object's centre) at
/// motion time `tau`, the object clear for the first `clear` action steps only.
fn lunge_from(
    e: &mut Expert,
    scene: &Scene,
    (tau, stopped): (f64, bool),
    tip: Vector3<f64>,
    clear: usize,
) -> Option<(Vector3<f64>, f64, f64, f64)> {
    e.state.clear_at = (0..200).map(|k| k < clear).collect();
    let (p, q, ee) = lunge_setup(e, scene, (tau, stopped), tip);
    let cloud = crate::camera::PointCloud::default();
    let obs = observed(0, ee, &cloud, None);
    let Motion::Delta { translation, rotation } = e.lunge(&q, &obs, &p)? else {
        panic!("a lunge is a delta")
    };
    assert!(Vector3::from(translation).norm() <= crate::policy::MAX_DELTA_TRANSLATION + 1e-12);
    let moved = ee * crate::policy::delta_pose(&translation, &rotation);
    let tip_of = |hand: &Pose| (hand * Point3::new(0.0, 0.0, robot::TIP_OFFSET)).coords;
    let step = tip_of(&moved) - tip_of(&ee);
    let turn = crate::policy::delta_pose(&[0.0; 3], &rotation).rotation.angle();
    Some((step, tip.norm(), (tip + step).norm(), turn))
}

/// The privileged view, the ready configuration and its hand pose, with the base placed so
/// that the gripper tip is at `tip` from the centre of the object one step ahead.
fn lunge_setup<'a>(
    e: &Expert,
    scene: &'a Scene,
    (tau, stopped): (f64, bool),
    tip: Vector3<f64>,
) -> (Privileged<'a>, Joints, Pose) {
    let mut p = privileged(scene, tau, stopped);
    let centre = e.scripted_ahead(&p, tau + STEP_DT).translation.vector;
    let q = robot::READY;
    let at_ready = robot::fk_link(&q, robot::Link::Tip, FINGER_MAX).translation.vector;
    p.base = Pose::from_parts((centre + tip - at_ready).into(), UnitQuaternion::identity());
    let ee = p.base * robot::fk_link(&q, robot::Link::Hand, FINGER_MAX);
    (p, q, ee)
}

#[test]
fn while_the_human_moves_each_waypoint_keeps_off_the_hand_where_it_will_be() {
    let (scene, mut e) = expert_on_a_scene();
    let p = privileged(&scene, 1.0, false);
    // 0.8 rad of q1: 10 action steps of L, spread over the waypoints.
    let q = robot::READY;
    let mut goal = q;
    goal[0] += 10.0 * e.params.step_length;
    let hand_at = |o: &Obstacles| o.capsules[0].0;
    let shapes = ObstacleShapes::of(&p);
    let hand_when = |e: &Expert, tau: f64| hand_at(&e.obstacles(&p, &shapes, &scene.object_pose(tau)));
    assert!((hand_when(&e, 1.0) - hand_when(&e, 1.0 + 10.0 * STEP_DT)).norm() > 0.05, "the hand moves");
    let t = e.params.chomp.waypoints;
    let far = scene.object_pose(1.0 + 20.0 * STEP_DT);
    let o = e.timed_obstacles(&q, &goal, &p, &far);
    assert_eq!(o.len(), t);
    for i in [0, 10, t - 2] {
        let tau = 1.0 + 10.0 * i as f64 / (t - 1) as f64 * STEP_DT;
        assert!((hand_at(&o[i]) - hand_when(&e, tau)).norm() < 1e-9, "waypoint {i}");
    }
    assert!((hand_at(&o[t - 1]) - hand_at(&e.obstacles(&p, &shapes, &far))).norm() < 1e-12);
    // Aimed at a moment before the arm arrives: held there from that moment on.
    let near = scene.object_pose(1.0 + 3.0 * STEP_DT);
    let o = e.timed_obstacles(&q, &goal, &p, &near);
    assert!((hand_at(&o[5]) - hand_when(&e, 1.0 + 50.0 / 29.0 * STEP_DT)).norm() < 1e-9);
    for w in &o[9..] {
        assert!((hand_at(w) - hand_at(&e.obstacles(&p, &shapes, &near))).norm() < 1e-9);
    }
    // At rest, without foresight, or off: the target's obstacles throughout.
    let single = |e: &Expert, p: &Privileged| {
        let o = e.timed_obstacles(&q, &goal, p, &far);
        o.len() == 1 && (hand_at(&o[0]) - hand_at(&e.obstacles(p, &shapes, &far))).norm() < 1e-12
    };
    assert!(single(&e, &privileged(&scene, 1.0, true)));
    e.params.variant = Variant::Dense;
    assert!(single(&e, &p));
    e.params.variant = Variant::Landmark;
    e.params.ablations.timed_obstacles = false;
    assert!(single(&e, &p));
}

/// The object's pose at motion time `tau`, and the horizontal direction from it opposite
/// the human hand (level with the object: below it may be the table).
fn away_from_hand(scene: &Scene, tau: f64) -> (Pose, Vector3<f64>) {
    let object = scene.object_pose(tau);
    let hand = scene.hand.capsules_in_object();
    let mut to_hand = object.rotation * hand.iter().map(|c| c.a.coords + c.b.coords).sum::<Vector3<f64>>();
    to_hand.z = 0.0;
    (object, -to_hand.normalize())
}

#[test]
fn a_lunge_stops_the_human_inside_a_closing_clear_window() {
    let (scene, mut e) = expert_on_a_scene();
    let moving = (1.0, false);
    let k = step_at(1.0);
    let (stop, radius) = (scene.preset.stop_distance, scene.object.bounding_radius());
    let (object, away) = away_from_hand(&scene, 1.0 + STEP_DT);
    let hand = scene.hand.capsules_in_object();
    // The tip 0.15 m beyond the stop distance from the object's bounding sphere, the window
    // ending 8 steps on: one step of 0.06 m, straight towards the object.
    let tip = away * (radius + stop + 0.15);
    // (The lunge's turn has its own test.)
    e.params.lunge_turn = 0.0;
    let (step, before, after, turn) = lunge_from(&mut e, &scene, moving, tip, k + 8).expect("a lunge");
    assert_eq!(turn, 0.0, "only translates");
    let max = crate::policy::MAX_DELTA_TRANSLATION;
    assert!((step.norm() - max).abs() < 1e-9, "{}", step.norm());
    assert!(after < before - 0.05, "towards the object: {before} -> {after}");
    // A window longer than lunge_steps: the arm's plan has the time to meet the object there.
    let steps = e.params.lunge_steps;
    assert!(lunge_from(&mut e, &scene, moving, tip, k + steps + 1).is_none());
    // A window too short for the lunge to stop the human inside it (three steps needed at
    // least, and the one after them).
    assert!(lunge_from(&mut e, &scene, moving, tip, k + 3).is_none());
    // Beyond lunge_reach; with the object not in a clear window; with the human at rest.
    let far = away * (radius + stop + e.params.lunge_reach + 0.05);
    assert!(lunge_from(&mut e, &scene, moving, far, k + 8).is_none());
    assert!(lunge_from(&mut e, &scene, moving, tip, k).is_none());
    assert!(lunge_from(&mut e, &scene, (1.0, true), tip, k + 8).is_none());
    // Near the object, the last step ends inside the stop distance; with the tip on a
    // finger of the hand the open gripper would stay on it.
    let (step, ..) = lunge_from(&mut e, &scene, moving, away * (radius + 0.05), k + 8).expect("a lunge");
    assert!(step.norm() < max);
    let finger = object.rotation * ((hand[0].a.coords + hand[0].b.coords) / 2.0);
    assert!(lunge_from(&mut e, &scene, moving, finger, k + 8).is_none());
    e.params.lunge_steps = 0;
    assert!(lunge_from(&mut e, &scene, moving, tip, k + 8).is_none(), "off");
}

#[test]
fn a_lunge_turns_the_gripper_about_its_tip_towards_a_grasp_it_can_take() {
    let (scene, mut e) = expert_on_a_scene();
    let moving = (1.0, false);
    let k = step_at(1.0);
    let (stop, radius) = (scene.preset.stop_distance, scene.object.bounding_radius());
    let (_, away) = away_from_hand(&scene, 1.0 + STEP_DT);
    let far = away * (radius + stop + 0.3);
    e.state.clear_at = (0..200).map(|i| i < k + 12).collect();
    let (p, q, ee) = lunge_setup(&e, &scene, moving, far);
    // Turned by its share of the rotation, at most lunge_turn, about the tip, and towards
    // a grasp's orientation with the object where it will be after the steps.
    let steps = 3;
    let turned = e.lunge_turned(&q, &p, &ee, steps).expect("a grasp to turn towards");
    let turn = turned.rotation.angle_to(&ee.rotation);
    assert!(turn > 0.01 && turn <= e.params.lunge_turn + 1e-9, "{turn}");
    let tip_of = |h: &Pose| (h * Point3::new(0.0, 0.0, robot::TIP_OFFSET)).coords;
    assert!((tip_of(&turned) - tip_of(&ee)).norm() < 1e-9, "about the tip");
    let later = e.scripted_ahead(&p, p.motion_time + (steps + 1) as f64 * STEP_DT);
    let towards = e.grasps.candidates.iter().any(|c| {
        let want = (later * c.pose).rotation;
        let (from, to) = (ee.rotation.angle_to(&want), turned.rotation.angle_to(&want));
        (from - to - turn).abs() < 1e-6
            && (turn - (from / steps as f64).min(e.params.lunge_turn)).abs() < 1e-6
    });
    assert!(towards, "the turn goes straight towards a candidate grasp's orientation");
    // The lunge's step carries the turn while the tip is farther than lunge_turn_until
    // beyond the stop distance, and the tip still closes on the object.
    let (_, before, after, turn) = lunge_from(&mut e, &scene, moving, far, k + 12).expect("a lunge");
    assert!(turn > 0.01 && turn <= e.params.lunge_turn + 1e-9, "{turn}");
    assert!(after < before - 0.04, "towards the object: {before} -> {after}");
    // Nearer than that (here the last step, which ends inside the stop distance), the
    // lunge only translates.
    let near = away * (radius + 0.05);
    let (.., turn) = lunge_from(&mut e, &scene, moving, near, k + 12).expect("a lunge");
    assert_eq!(turn, 0.0);
    // Without a grasp to take, nothing to turn towards.
    e.state.blocked = (0..e.grasps.candidates.len()).collect();
    assert!(e.lunge_turned(&q, &p, &ee, steps).is_none());
}

#[test]
fn the_expert_holds_off_while_no_retreat_would_clear_the_hand() {
    let (scene, mut e) = expert_on_a_scene();
    let steps = e.params.hold_off_steps;
    // Clear from step 10 on.
    e.state.clear_at = (0..100).map(|k| k >= 10).collect();
    assert!(e.holding_off(&privileged(&scene, 0.0, false)));
    // Within hold_off_steps of the clear moment: go in.
    assert!(!e.holding_off(&privileged(&scene, (10 - steps) as f64 * STEP_DT, false)));
    assert!(e.holding_off(&privileged(&scene, (9 - steps) as f64 * STEP_DT, false)));
    // Once the human has stopped there is nothing to wait for.
    assert!(!e.holding_off(&privileged(&scene, 0.0, true)));
    // Nor once the motion is over, where no retreat clears either (the expert used to wait
    // there until the episode timed out).
    let end = scene.trajectory.duration();
    e.state.clear_at = vec![false; (end / STEP_DT).ceil() as usize + 1];
    assert!(e.holding_off(&privileged(&scene, end - 2.0 * STEP_DT, false)));
    assert!(!e.holding_off(&privileged(&scene, end, false)));
    // Turned off.
    e.params.hold_off = 0.0;
    assert!(!e.holding_off(&privileged(&scene, 0.0, false)));
}

#[test]
fn the_plan_is_kept_while_the_object_stays_where_it_was_made_for() {
    let (scene, mut e) = expert_on_a_scene();
    let q = robot::READY;
    let cloud = crate::camera::PointCloud::default();
    // The arm does not move (its joints are given), so the plan is never used up.
    let plans = |e: &mut Expert, tau: f64, stopped: bool, nudge: f64| {
        e.reset(&scene);
        e.state.clear_at = vec![true; 200];
        for step in 0..12 {
            let mut p = privileged(&scene, tau, stopped);
            // The base moves with the object, so that it is as reachable at any tau as at 1 s.
            let shift = p.object_pose.translation.vector - scene.object_pose(1.0).translation.vector;
            p.base = Pose::translation(-0.2 + shift.x, shift.y, 0.6 + shift.z);
            if step >= 6 {
                p.object_pose.translation.vector.x += nudge;
            }
            let ee = p.base * robot::fk_link(&q, robot::Link::Hand, FINGER_MAX);
            e.act(&observed(step, ee, &cloud, Some(p)));
        }
        // (Plans made, and tried where none was found.)
        e.diag.plan_ms.len() + e.diag.failed_plans
    };
    let end = scene.trajectory.duration();
    // (Aiming P steps ahead: the plan made at 1 s no longer meets the object a period on.)
    e.params.reach_ahead = 0.0;
    assert!(plans(&mut e, 1.0, false, 0.0) >= 3, "while the human moves: every period");
    e.params.reach_ahead = ExpertParams::default().reach_ahead;
    assert_eq!(plans(&mut e, 1.0, true, 0.0), 1, "stopped, object still: one plan");
    assert_eq!(plans(&mut e, 1.0, true, 0.005), 1, "moved within keep_plan");
    assert_eq!(plans(&mut e, 1.0, true, 0.02), 2, "moved beyond keep_plan: planned again");
    // A human whose motion has ended before the robot came near stands as still.
    assert_eq!(plans(&mut e, end, false, 0.0), 1, "motion over, object still: one plan");
    // While the human moves, a plan that still meets the object where it was made for is
    // kept (here: the object stays on its script) and one that no longer does is not.
    assert_eq!(plans(&mut e, end - 0.5, false, 0.0), 1, "moving, the plan still meets it");
    assert!(plans(&mut e, end - 0.5, false, 0.1) >= 2, "moving, the object off its script");
    e.params.keep_meeting = 0.0;
    assert!(plans(&mut e, end - 0.5, false, 0.0) >= 3, "half a second before its end: every period");
    e.params.keep_plan = -1.0;
    assert!(plans(&mut e, 1.0, true, 0.0) >= 3, "off: every period");
    assert!(plans(&mut e, end, false, 0.0) >= 3, "off, motion over: every period");
}

#[test]
fn a_gripper_that_stops_short_of_the_grasp_twice_closes_where_it_is() {
    let (scene, mut e) = expert_on_a_scene();
    let cloud = crate::camera::PointCloud::default();
    // The human at rest, the grasp at the object's origin and the arm's plan used up, the
    // hand `behind` metres back along the approach axis: the first plan's end, then the
    // next's. Returns whether the second closes.
    let closes = |e: &mut Expert, first: f64, second: f64| {
        e.reset(&scene);
        with_one_grasp(e);
        let mut close = false;
        for (step, behind) in [(0, first), (1, second)] {
            (e.state.grasp, e.state.plan) = (Some(0), Vec::new());
            let p = on_the_base(&scene, 1.0, true);
            let ee = p.object_pose * Pose::translation(0.0, 0.0, -behind);
            close = e.act(&observed(step, ee, &cloud, Some(p))).close_gripper;
            assert!(step == 1 || !close, "the first end short of the grasp is no close");
        }
        close
    };
    assert!(closes(&mut e, 0.009, 0.009), "no nearer: the object is pushed ahead, close");
    assert!(closes(&mut e, 0.012, 0.011), "less than 2 mm nearer");
    assert!(!closes(&mut e, 0.014, 0.009), "still closing in: approach again");
    assert!(!closes(&mut e, 0.02, 0.02), "further back than stall_close");
    assert!(closes(&mut e, 0.02, 0.005), "within the tolerance: close as ever");
    e.params.stall_close = 0.0;
    assert!(!closes(&mut e, 0.009, 0.009), "off");
}

#[test]
fn a_gripper_already_on_the_grasp_closes_before_its_plan_ends() {
    let (scene, mut e) = expert_on_a_scene();
    let cloud = crate::camera::PointCloud::default();
    // The human at rest, the grasp at the object's origin, the hand `behind` metres back
    // along the approach axis with `left` waypoints of the plan still to go.
    let closes = |e: &mut Expert, behind: f64, left: usize| {
        e.reset(&scene);
        with_one_grasp(e);
        let mut w = [FINGER_MAX; 9];
        w[..7].copy_from_slice(&robot::READY);
        (e.state.grasp, e.state.plan, e.state.cursor) = (Some(0), vec![w; left + 1], 0);
        let p = on_the_base(&scene, 1.0, true);
        let ee = p.object_pose * Pose::translation(0.0, 0.0, -behind);
        e.act(&observed(0, ee, &cloud, Some(p))).close_gripper
    };
    let tp = e.params.grasp_tolerance.0;
    assert!(closes(&mut e, 0.4 * tp, 2), "on the grasp: close now");
    assert!(!closes(&mut e, 0.8 * tp, 2), "within the tolerance, not its half: go on");
    assert!(closes(&mut e, 0.8 * tp, 0), "at the plan's end the whole tolerance holds");
    e.params.early_close = 0.0;
    assert!(!closes(&mut e, 0.4 * tp, 2), "off");
    assert!(closes(&mut e, 0.4 * tp, 0));
}

#[test]
fn holding_off_the_expert_steps_back_before_the_human_would_stop() {
    let (scene, mut e) = expert_on_a_scene();
    // No retreat clears until step 10: the expert holds off at the start.
    e.state.clear_at = (0..100).map(|k| k >= 10).collect();
    let q = robot::READY;
    let cloud = crate::camera::PointCloud::default();
    let tip = robot::fk_link(&q, robot::Link::Tip, FINGER_MAX);
    // A robot base that puts the gripper tip `gap` metres from the object's origin.
    let act = |e: &mut Expert, gap: f64| {
        let mut p = privileged(&scene, 0.0, false);
        p.base = p.object_pose * Pose::translation(0.0, 0.0, -gap) * tip.inverse();
        let ee = p.base * robot::fk_link(&q, robot::Link::Hand, FINGER_MAX);
        e.act(&observed(0, ee, &cloud, Some(p)))
    };
    let back = Motion::Delta { translation: [0.0, 0.0, -e.params.step_back], rotation: [0.0; 3] };
    // Tip at the object: back along the approach axis, without closing.
    let a = act(&mut e, 0.0);
    assert_eq!(a.motion, back);
    assert!(!a.close_gripper);
    // A metre away the human is not about to stop: the plan is followed.
    assert_ne!(act(&mut e, 1.0).motion, back);
    // Off: no stepping back.
    e.params.keep_away = 0.0;
    assert_ne!(act(&mut e, 0.0).motion, back);
}

#[test]
fn the_expert_steps_back_where_the_next_step_would_stop_the_human_unclear() {
    let (scene, mut e) = expert_on_a_scene();
    // Clear now and from step 2 on, not at step 1: no hold-off, but stopping the human on the
    // next step would leave no clear retreat.
    e.state.clear_at = (0..100).map(|k| k != 1).collect();
    let q = robot::READY;
    let cloud = crate::camera::PointCloud::default();
    let tip = robot::fk_link(&q, robot::Link::Tip, FINGER_MAX);
    let act = |e: &mut Expert, gap: f64, stopped: bool| {
        let mut p = privileged(&scene, 0.0, stopped);
        p.base = p.object_pose * Pose::translation(0.0, 0.0, -gap) * tip.inverse();
        let ee = p.base * robot::fk_link(&q, robot::Link::Hand, FINGER_MAX);
        e.act(&observed(0, ee, &cloud, Some(p)))
    };
    let back = Motion::Delta { translation: [0.0, 0.0, -e.params.step_back], rotation: [0.0; 3] };
    assert!(!e.holding_off(&privileged(&scene, 0.0, false)));
    assert_eq!(act(&mut e, 0.0, false).motion, back, "the tip at the object: back");
    assert_ne!(act(&mut e, 1.0, false).motion, back, "a metre away nobody stops");
    assert_ne!(act(&mut e, 0.0, true).motion, back, "at rest, stepping back cannot help");
    e.state.clear_at[1] = true;
    assert_ne!(act(&mut e, 0.0, false).motion, back, "the next step clear: go on");
    e.state.clear_at[1] = false;
    e.params.keep_away = 0.0;
    assert_eq!(act(&mut e, 0.0, false).motion, back, "its own switch, not the hold-off's");
    e.params.guard_unclear = 0.0;
    assert_ne!(act(&mut e, 0.0, false).motion, back, "off");
}

#[test]
fn a_timed_destination_plan_ends_no_sooner_than_the_motion() {
    let (scene, mut e) = expert_on_a_scene();
    let p = privileged(&scene, 0.0, false);
    // 0.3 rad of joint travel: four steps at L = 0.08.
    e.params.step_length = 0.08;
    let a = robot::READY;
    let mut b = a;
    b[0] += 0.3;
    let left = (scene.trajectory.duration() / STEP_DT).ceil() as usize;
    assert!(left > 40, "{left} steps of motion");
    let steps = |e: &mut Expert, variant, timing| {
        (e.params.variant, e.params.destination_timing) = (variant, timing);
        e.set_plan(&[a, b], 0, &p);
        assert_eq!(e.state.plan.last().unwrap()[..7], b, "the plan ends where the path does");
        e.state.plan.clone()
    };
    assert_eq!(steps(&mut e, Variant::Destination, DestinationTiming::AtOnce).len() - 1, 4);
    assert_eq!(steps(&mut e, Variant::Landmark, DestinationTiming::Delayed).len() - 1, 4, "destination only");
    let slowed = steps(&mut e, Variant::Destination, DestinationTiming::Slowed);
    assert!((left..=left + 1).contains(&(slowed.len() - 1)), "{} steps against {left}", slowed.len() - 1);
    let step = robot::joint_distance(slowed[0][..7].try_into().unwrap(), slowed[1][..7].try_into().unwrap());
    assert!((step - 0.3 / left as f64).abs() < 1e-3, "{step}");
    let delayed = steps(&mut e, Variant::Destination, DestinationTiming::Delayed);
    assert_eq!(delayed.len() - 1, left);
    assert!(delayed[..left - 3].iter().all(|w| w[..7] == a), "held at the start, then at L");
    assert!(delayed[left - 3][..7] != a);
}

#[test]
fn where_the_hand_leaves_few_grasps_clear_more_are_sampled_clear_of_it() {
    let preset = Preset::by_name("t0").unwrap();
    // A hand wrapped round the object: one of its set's 150 grasps clears the hand.
    let scene = synthesize(&preset, 13140, &ObjectSource::Procedural).unwrap();
    let hand = scene.hand.capsules_in_object();
    let params = ExpertParams::default();
    assert_eq!(scene.grasps.clear_of_hand(&hand, params.hand_margin).len(), 1);
    let pool = GraspPool::for_scene(&scene, &params);
    // Each grasp in both orientations.
    assert!(pool.candidates.len() >= 2 * params.min_clear_grasps, "{}", pool.candidates.len());
    let open = robot::gripper_compound(FINGER_MAX);
    let caps = crate::grasps::inflated(&hand, params.hand_margin);
    assert!(pool.candidates.iter().all(|c| !crate::grasps::touches(&open, &c.pose, &caps)));
    // The same scene gives the same grasps.
    let again = GraspPool::for_scene(&scene, &params);
    let poses = |p: &GraspPool| p.candidates.iter().map(|c| c.pose.to_homogeneous()).collect::<Vec<_>>();
    assert_eq!(poses(&pool), poses(&again));
    // Without the sampling, that one grasp is all there is to aim at.
    let off = GraspPool::for_scene(&scene, &ExpertParams { min_clear_grasps: 0, ..Default::default() });
    assert_eq!(off.candidates.len(), 2);
    assert!(off.reserve.is_empty());
}

#[test]
fn a_scene_whose_hand_leaves_enough_grasps_clear_keeps_the_objects_set() {
    let (scene, e) = expert_on_a_scene();
    let params = ExpertParams::default();
    let clear = scene.grasps.clear_of_hand(&scene.hand.capsules_in_object(), params.hand_margin);
    assert!(clear.len() >= params.min_clear_grasps);
    let off = GraspPool::for_scene(&scene, &ExpertParams { min_clear_grasps: 0, ..Default::default() });
    let poses = |c: &[Candidate]| c.iter().map(|c| c.pose.to_homogeneous()).collect::<Vec<_>>();
    assert_eq!(poses(&e.grasps.candidates), poses(&off.candidates));
    assert_eq!(poses(&e.grasps.reserve), poses(&off.reserve));
}

#[test]
fn goals_are_ordered_by_the_travel_and_the_retreat_they_take() {
    let (scene, mut e) = expert_on_a_scene();
    let p = privileged(&scene, 0.0, true);
    // The object at the retreat's goal; candidate 0 puts the hand 0.45 m off it (10 retreat
    // steps beyond the 0.15 radius), candidate 1 on it (none).
    let target = Pose::translation(p.goal.x, p.goal.y, p.goal.z);
    let closed = Arc::new(robot::gripper_compound(0.01));
    e.grasps.candidates = vec![
        Candidate { pose: Pose::translation(0.0, 0.45, 0.0), closed: closed.clone() },
        Candidate { pose: Pose::identity(), closed },
    ];
    let q = READY;
    let moved = |steps: f64| {
        let mut g = q;
        g[0] += steps * e.params.step_length;
        g
    };
    // Two steps of travel and ten of retreat come after five of travel and none of retreat.
    let mut goals = vec![(moved(2.0), 0, 0.08), (moved(5.0), 1, 0.08)];
    e.order_goals(&q, &p, &target, &mut goals);
    assert_eq!(goals.iter().map(|g| g.1).collect::<Vec<_>>(), vec![1, 0]);
    // Against thirteen steps of travel, two and ten are fewer.
    let mut goals = vec![(moved(2.0), 0, 0.08), (moved(13.0), 1, 0.08)];
    e.order_goals(&q, &p, &target, &mut goals);
    assert_eq!(goals.iter().map(|g| g.1).collect::<Vec<_>>(), vec![0, 1]);
}

#[test]
fn parameters_written_before_the_clear_grasp_sampling_read_with_it_on() {
    let mut old = serde_json::to_value(ExpertParams::default()).unwrap();
    old.as_object_mut().unwrap().remove("min_clear_grasps");
    let read: ExpertParams = serde_json::from_value(old).unwrap();
    assert_eq!(read.min_clear_grasps, ExpertParams::default().min_clear_grasps);
}
