use nalgebra::Point3;
use proptest::prelude::*;

use super::*;
use crate::objects::ObjectSource;

fn t0() -> Preset {
    Preset::by_name("t0").unwrap()
}

fn inside(p: &Point3<f64>, lo: [f64; 3], hi: [f64; 3]) -> bool {
    (0..3).all(|i| p[i] >= lo[i] - 1e-12 && p[i] <= hi[i] + 1e-12)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn trajectories_respect_every_bound_of_a11(id in 0u64..2_000_000) {
        let preset = t0();
        let p = &preset.trajectory;
        let idx = SceneIndex::of(&preset, id).unwrap();
        let tr = synthesize_trajectory(&preset, &idx);
        prop_assert_eq!(tr.segments.len(), p.endpoints);
        prop_assert!(inside(&tr.segments[0].start, p.start_lo, p.start_hi));
        let mut t = 0.0;
        for (i, s) in tr.segments.iter().enumerate() {
            prop_assert!(inside(&s.end, p.activity_lo, p.activity_hi));
            prop_assert!((p.speed.0..=p.speed.1).contains(&s.speed));
            prop_assert!((p.angular_speed.0..=p.angular_speed.1).contains(&s.angular_speed));
            prop_assert!((s.axis.norm() - 1.0).abs() < 1e-12);
            prop_assert!((s.start_time - t).abs() < 1e-12);
            prop_assert!((s.end_time - s.start_time - s.length / s.speed).abs() < 1e-9);
            if i > 0 {
                // Segments join: position and orientation are continuous.
                let prev = &tr.segments[i - 1];
                prop_assert!((prev.end - s.start).norm() < 1e-12);
                let q_end = prev.pose_at(prev.end_time - prev.start_time).rotation;
                prop_assert!(q_end.angle_to(&s.start_orientation) < 1e-9);
            }
            t = s.end_time;
        }
        prop_assert!((tr.object_pose(0.0).translation.vector - tr.segments[0].start.coords).norm() < 1e-9);
        prop_assert!((tr.object_pose(tr.duration() + 1.0).translation.vector - tr.segments.last().unwrap().end.coords).norm() < 1e-9);
    }

    #[test]
    fn arc_speed_is_constant_within_one_percent(id in prop_oneof![Just(48_015u64), 0u64..2_000_000]) {
        let preset = t0();
        let tr = synthesize_trajectory(&preset, &SceneIndex::of(&preset, id).unwrap());
        let dt = 1e-3;
        for s in &tr.segments {
            let n = ((s.end_time - s.start_time) / dt) as usize;
            for k in (0..n.saturating_sub(1)).step_by(7) {
                // Path length over [t, t + dt] from 16 sub-chords (a single chord under-measures
                // the arc where the curve turns sharply, as near a cusp).
                let t0 = k as f64 * dt;
                let len: f64 = (0..16)
                    .map(|j| {
                        let a = s.pose_at(t0 + j as f64 * dt / 16.0).translation.vector;
                        let b = s.pose_at(t0 + (j + 1) as f64 * dt / 16.0).translation.vector;
                        (b - a).norm()
                    })
                    .sum();
                let v = len / dt;
                prop_assert!((v - s.speed).abs() <= 0.01 * s.speed, "speed {} vs {}", v, s.speed);
            }
        }
    }

    #[test]
    fn rotation_turns_about_the_axis_at_the_angular_speed(id in 0u64..2_000_000) {
        let preset = t0();
        let tr = synthesize_trajectory(&preset, &SceneIndex::of(&preset, id).unwrap());
        for s in &tr.segments {
            let tau = 0.37f64.min(s.end_time - s.start_time);
            let q0 = s.pose_at(0.0).rotation;
            let q1 = s.pose_at(tau).rotation;
            let rel = q1 * q0.inverse();
            prop_assert!((rel.angle() - s.angular_speed * tau).abs() < 1e-9);
            if let Some(axis) = rel.axis() {
                prop_assert!((axis.into_inner() - s.axis).norm() < 1e-6);
            }
        }
    }
}

#[test]
fn key_points_scatter_with_sigma_point_two() {
    let preset = t0();
    let mut sum = 0.0;
    let mut sum2 = 0.0;
    let mut n = 0.0;
    for id in 0..3000 {
        let tr = synthesize_trajectory(&preset, &SceneIndex::of(&preset, id * 613).unwrap());
        for s in &tr.segments {
            let d = s.key - nalgebra::center(&s.start, &s.end);
            for i in 0..3 {
                sum += d[i];
                sum2 += d[i] * d[i];
                n += 1.0;
            }
        }
    }
    let mean = sum / n;
    let sd = (sum2 / n - mean * mean).sqrt();
    assert!(mean.abs() < 0.01, "mean {mean}");
    assert!((sd - 0.2).abs() < 0.01, "sd {sd}");
}

#[test]
fn trajectories_last_about_eight_seconds() {
    let preset = t0();
    let n = 2000;
    let total: f64 = (0..n)
        .map(|id| synthesize_trajectory(&preset, &SceneIndex::of(&preset, id * 997).unwrap()).duration())
        .sum();
    let mean = total / n as f64;
    eprintln!("mean duration {mean:.2} s");
    assert!((6.5..9.5).contains(&mean), "mean duration {mean}");
}

#[test]
fn scene_ids_and_splits() {
    let preset = t0();
    assert!(preset.num_scenes() > 1_000_000);
    let i = SceneIndex::of(&preset, 20 * 9 + 3).unwrap();
    assert_eq!((i.object_index, i.trajectory_index, i.split), (9, 3, Split::Test));
    assert_eq!(SceneIndex::of(&preset, 20 * 18).unwrap().split, Split::Val);
    assert_eq!(SceneIndex::of(&preset, 0).unwrap().split, Split::Train);
    let err = SceneIndex::of(&preset, preset.num_scenes()).unwrap_err();
    assert!(err.to_string().contains("outside preset 't0'"), "{err}");
    assert!(Preset::by_name("t9").unwrap_err().to_string().contains("unknown benchmark preset 't9'"));
}

#[test]
fn hand_follows_the_object_and_holds_it() {
    let preset = t0();
    for id in [0u64, 41, 1_234_567] {
        let scene = synthesize(&preset, id, &ObjectSource::Procedural).unwrap();
        let field = crate::hand::DistanceField::new(&scene.object);
        let caps = scene.hand.capsules_in_object();
        assert!(field.min_over(&caps) >= -crate::hand::PENETRATION_TOLERANCE - 1e-6);
        assert!(scene.hand.contacts.iter().filter(|c| **c).count() >= 2);
        let mut t = 0.0;
        while t <= scene.trajectory.duration() {
            let o = scene.object_pose(t);
            let h = scene.hand_pose_for(&o);
            // hand = object * T_object^hand, checked through a point.
            let p = Point3::new(0.01, -0.02, 0.03);
            let expect = o * (scene.hand.object_to_hand * p);
            assert!((h * p - expect).norm() < 1e-12);
            t += 0.05;
        }
    }
}

#[test]
fn synthesis_is_deterministic_and_seeds_differ() {
    let preset = t0();
    let a = synthesize(&preset, 77, &ObjectSource::Procedural).unwrap();
    let b = synthesize(&preset, 77, &ObjectSource::Procedural).unwrap();
    let c = synthesize(&preset, 78, &ObjectSource::Procedural).unwrap();
    let ser = |s: &Scene| serde_json::to_string(&(&s.trajectory, &s.hand, &s.object.mesh)).unwrap();
    assert_eq!(ser(&a), ser(&b));
    assert_ne!(ser(&a), ser(&c));
    // Same object (77 and 78 are trajectories 17 and 18 of object 3), different motion.
    assert_eq!(a.object.mesh, c.object.mesh);
}

#[test]
fn presets_share_scenes_and_differ_in_behaviour() {
    let t0 = synthesize(&t0(), 5, &ObjectSource::Procedural).unwrap();
    let sim = synthesize(&Preset::by_name("simultaneous").unwrap(), 5, &ObjectSource::Procedural).unwrap();
    let seq = synthesize(&Preset::by_name("sequential").unwrap(), 5, &ObjectSource::Procedural).unwrap();
    assert_eq!(t0.trajectory.duration(), sim.trajectory.duration());
    // The hold setting is t0's motion cut at its first endpoint.
    assert_eq!(seq.trajectory.segments.len(), 1);
    assert_eq!(seq.trajectory.duration(), t0.trajectory.segments[0].end_time);
    assert_eq!(t0.hand.object_to_hand, seq.hand.object_to_hand);
    assert_eq!(t0.robot_start_time(), 0.0);
    assert_eq!(seq.robot_start_time(), seq.trajectory.duration());
}

#[test]
fn reactive_human_stops_for_good_when_the_tip_comes_close() {
    let scene = synthesize(&t0(), 11, &ObjectSource::Procedural).unwrap();
    let mut pb = Playback::new(&scene);
    let far = Point3::new(5.0, 5.0, 5.0);
    let dt = 0.13;
    let mut t = 0.0;
    while t < 1.0 {
        pb.update(&scene, t, Some(&far));
        t += dt;
    }
    assert!(pb.stopped_at().is_none());
    // Put the tip 0.09 from a surface point (outside the object, along the point's normal-ish
    // direction from the centre): within 0.1, so the human stops at this motion time.
    let o = scene.object_pose(t);
    let sp = scene.object.surface_points(512)[0];
    let dir = sp.coords.normalize();
    let tip = o * Point3::from(sp.coords + dir * 0.09);
    let tau = pb.update(&scene, t, Some(&tip));
    assert_eq!(pb.stopped_at(), Some(tau));
    // The tip leaves; the human stays stopped.
    for k in 1..20 {
        let later = pb.update(&scene, t + k as f64 * dt, Some(&far));
        assert_eq!(later, tau);
    }
    assert!((pb.object_pose(&scene).translation.vector - o.translation.vector).norm() < 1e-12);
}

#[test]
fn pausing_human_holds_while_the_tip_is_close_and_goes_on_after() {
    let scene = synthesize(&Preset::by_name("t0-pause").unwrap(), 11, &ObjectSource::Procedural).unwrap();
    let reactive = synthesize(&t0(), 11, &ObjectSource::Procedural).unwrap();
    assert_eq!(scene.trajectory.duration(), reactive.trajectory.duration(), "t0's scenes");
    let mut pb = Playback::new(&scene);
    let far = Point3::new(5.0, 5.0, 5.0);
    let dt = 0.13;
    let t = 8.0 * dt;
    for k in 0..8 {
        assert_eq!(pb.update(&scene, k as f64 * dt, Some(&far)), k as f64 * dt);
    }
    let o = scene.object_pose(t);
    let sp = scene.object.surface_points(512)[0];
    let tip = o * Point3::from(sp.coords + sp.coords.normalize() * 0.09);
    let tau = pb.update(&scene, t, Some(&tip));
    assert_eq!(pb.stopped_at(), Some(tau));
    // Held for four more steps while the tip stays close.
    for k in 1..=4 {
        assert_eq!(pb.update(&scene, t + k as f64 * dt, Some(&tip)), tau);
    }
    // The tip leaves: this update still finds the pause, then the motion goes on from tau.
    assert_eq!(pb.update(&scene, t + 5.0 * dt, Some(&far)), tau);
    assert!(pb.stopped_at().is_none());
    let later = pb.update(&scene, t + 6.0 * dt, Some(&far));
    assert!((later - (tau + dt)).abs() < 1e-9, "{later} after a pause at {tau}");
    let end = scene.trajectory.duration();
    assert_eq!(pb.update(&scene, end + 10.0, Some(&far)), end);
}

#[test]
fn tip_just_beyond_the_stop_distance_does_not_stop() {
    let scene = synthesize(&t0(), 12, &ObjectSource::Procedural).unwrap();
    let mut pb = Playback::new(&scene);
    let o = scene.object_pose(0.0);
    // 0.1 + bounding radius + margin from the centre is beyond 0.1 of every surface point.
    let r = scene.object.bounding_radius();
    let tip = o * Point3::new(r + 0.101, 0.0, 0.0);
    pb.update(&scene, 0.0, Some(&tip));
    assert!(pb.stopped_at().is_none());
}

#[test]
fn simultaneous_and_sequential_never_stop() {
    for name in ["simultaneous", "sequential"] {
        let scene = synthesize(&Preset::by_name(name).unwrap(), 11, &ObjectSource::Procedural).unwrap();
        let mut pb = Playback::new(&scene);
        let on_object = scene.object_pose(0.5).translation.vector.into();
        pb.update(&scene, 0.5, Some(&on_object));
        assert!(pb.stopped_at().is_none());
        let end = scene.trajectory.duration();
        assert_eq!(pb.update(&scene, end + 3.0, Some(&on_object)), end);
    }
}

/// The holding grasp `synthesize_hand` would draw for `scene` (same random stream) if it did
/// not ask for robot grasps left clear.
fn unconstrained_hand(preset: &Preset, scene: &Scene) -> HandGrasp {
    let mut r = rng::stream(
        &format!("{}/hand", preset.scene_family),
        &[scene.index.object_index, scene.index.trajectory_index],
    );
    hand::sample_grasp(&scene.object, &|_| 0, 0, &[], &mut r)
}

#[test]
fn holding_grasps_leave_robot_grasps_clear() {
    // Test-split scenes (objects 9, 19, ...): the scene's hand against the hand the same
    // random stream gives without the robot-grasp requirement.
    let preset = t0();
    let (mut blocked, mut blocked_unconstrained, mut graspable) = (0, 0, 0);
    for k in 0..40u64 {
        let id = (10 * k + 9) * preset.trajectories_per_object;
        let scene = synthesize(&preset, id, &ObjectSource::Procedural).unwrap();
        if scene.grasps.grasps.len() < MIN_CLEAR_ROBOT_GRASPS {
            continue;
        }
        graspable += 1;
        let clear = |h: &HandGrasp| scene.grasps.clear_of_hand(&h.capsules_in_object(), 0.01).len();
        blocked += usize::from(clear(&scene.hand) < MIN_CLEAR_ROBOT_GRASPS);
        let free = unconstrained_hand(&preset, &scene);
        blocked_unconstrained += usize::from(clear(&free) < MIN_CLEAR_ROBOT_GRASPS);
    }
    assert!(graspable >= 35, "{graspable}");
    assert!(blocked < blocked_unconstrained, "{blocked} vs {blocked_unconstrained} without the requirement");
    assert!(blocked * 5 <= graspable, "{blocked} of {graspable} scenes leave too few robot grasps");
}

#[test]
fn a_hand_that_must_wrap_a_small_object_leaves_what_it_can() {
    // Test scenes whose small objects no holding grasp leaves 8 robot grasps clear: the hand
    // used to be the best-graded attempt and covered every robot grasp (no robot could succeed);
    // now it is the passing attempt that leaves the most.
    let preset = t0();
    for id in [4380u64, 5780, 11980] {
        let scene = synthesize(&preset, id, &ObjectSource::Procedural).unwrap();
        let clear = scene.grasps.clear_of_hand(&scene.hand.capsules_in_object(), 0.01).len();
        assert!(clear >= 1, "scene {id}: no robot grasp clear of the hand");
        let free = unconstrained_hand(&preset, &scene);
        let free_clear = scene.grasps.clear_of_hand(&free.capsules_in_object(), 0.01).len();
        assert!(clear >= free_clear, "scene {id}: {clear} clear, the unconstrained hand leaves {free_clear}");
    }
}

#[test]
fn a_small_object_no_curled_hand_leaves_a_grasp_of_is_held_in_a_pinch() {
    // Test scene 9780: object 489, 5 cm across. Every curled hold of the first two rounds
    // covered all 150 robot grasps (the expert never planned); the pinch holds it with the
    // thumb and the index, the palm back and the other fingers straight, and leaves some clear.
    let scene = synthesize(&t0(), 9780, &ObjectSource::Procedural).unwrap();
    let h = &scene.hand;
    let clear = scene.grasps.clear_of_hand(&h.capsules_in_object(), 0.01).len();
    assert!(clear >= 1, "no robot grasp clear of the pinch");
    assert!(h.contacts[0] && h.contacts[1], "thumb and index hold it: {:?}", h.contacts);
    assert_eq!(h.curls[2..], [0.0; 3], "the other fingers stay straight");
    let field = hand::DistanceField::new(&scene.object);
    let palm: Vec<_> = h.capsules_in_object().into_iter().filter(|c| c.part == hand::Part::Palm).collect();
    assert!(field.min_over(&palm) >= 0.01, "the palm is back from the object");
}
