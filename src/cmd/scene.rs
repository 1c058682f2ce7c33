//! `h2r scene`: a synthesized scene, as JSON or a summary.

use anyhow::bail;
use h2r_sim::math::pose_to_array;
use h2r_sim::scene::Scene;
use serde::Serialize;

use crate::output::{Format, print_json, round};

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    scene: super::SceneArgs,
    /// Sampling period of the printed trajectory, seconds.
    #[arg(long, default_value_t = 0.01)]
    sample_dt: f64,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

#[derive(Serialize)]
struct Report {
    seed: u64,
    benchmark: String,
    behaviour: &'static str,
    split: &'static str,
    object_index: u64,
    trajectory_index: u64,
    object: ObjectReport,
    hand: HandReport,
    duration_s: f64,
    segments: Vec<SegmentReport>,
    samples: Samples,
}

#[derive(Serialize)]
struct ObjectReport {
    index: u64,
    family: &'static str,
    name: String,
    dimensions: [f64; 3],
    mass: f64,
    friction: f64,
    mesh_vertices: usize,
    mesh_triangles: usize,
    convex_parts: usize,
}

#[derive(Serialize)]
struct HandReport {
    side: &'static str,
    scale: f64,
    finger_curls: [f64; 5],
    /// T_object^hand as [x, y, z, qx, qy, qz, qw].
    object_to_hand: [f64; 7],
    finger_contacts: [bool; 5],
    min_distance: f64,
}

#[derive(Serialize)]
struct SegmentReport {
    start_time: f64,
    end_time: f64,
    start_point: [f64; 3],
    key_point: [f64; 3],
    end_point: [f64; 3],
    speed: f64,
    length: f64,
    rotation_axis: [f64; 3],
    angular_speed: f64,
}

#[derive(Serialize)]
struct Samples {
    dt: f64,
    times: Vec<f64>,
    object_poses: Vec<[f64; 7]>,
    hand_poses: Vec<[f64; 7]>,
}

fn arr(p: &nalgebra::Point3<f64>) -> [f64; 3] {
    [p.x, p.y, p.z]
}

fn report(scene: &Scene, dt: f64) -> Report {
    let o = &scene.object;
    let n = (scene.trajectory.duration() / dt).floor() as usize;
    let times: Vec<f64> = (0..=n).map(|k| k as f64 * dt).collect();
    let object_poses: Vec<_> = times.iter().map(|&t| scene.object_pose(t)).collect();
    Report {
        seed: scene.index.scene_id,
        benchmark: scene.preset.name.clone(),
        behaviour: scene.preset.behaviour.name(),
        split: scene.index.split.name(),
        object_index: scene.index.object_index,
        trajectory_index: scene.index.trajectory_index,
        object: ObjectReport {
            index: o.index,
            family: o.family.name(),
            name: o.name.clone(),
            dimensions: [o.dimensions.x, o.dimensions.y, o.dimensions.z],
            mass: o.mass,
            friction: o.friction,
            mesh_vertices: o.mesh.vertices.len(),
            mesh_triangles: o.mesh.triangles.len(),
            convex_parts: o.parts.len(),
        },
        hand: HandReport {
            side: scene.hand.side.name(),
            scale: scene.hand.scale,
            finger_curls: scene.hand.curls,
            object_to_hand: pose_to_array(&scene.hand.object_to_hand),
            finger_contacts: scene.hand.contacts,
            min_distance: scene.hand.min_distance,
        },
        duration_s: scene.trajectory.duration(),
        segments: scene
            .trajectory
            .segments
            .iter()
            .map(|s| SegmentReport {
                start_time: s.start_time,
                end_time: s.end_time,
                start_point: arr(&s.start),
                key_point: arr(&s.key),
                end_point: arr(&s.end),
                speed: s.speed,
                length: s.length,
                rotation_axis: [s.axis.x, s.axis.y, s.axis.z],
                angular_speed: s.angular_speed,
            })
            .collect(),
        samples: Samples {
            dt,
            hand_poses: object_poses.iter().map(|p| pose_to_array(&scene.hand_pose_for(p))).collect(),
            object_poses: object_poses.iter().map(pose_to_array).collect(),
            times,
        },
    }
}

pub fn run(a: Args) -> anyhow::Result<()> {
    if !(a.sample_dt.is_finite() && a.sample_dt >= 1e-4 && a.sample_dt <= 13.0) {
        bail!("--sample-dt {}: must be between 0.0001 and 13 seconds", a.sample_dt);
    }
    let (_, scene) = a.scene.synthesize()?;
    let r = report(&scene, a.sample_dt);
    match a.format {
        Format::Json => print_json(&r),
        Format::Text => {
            println!("scene {} of preset {} ({}), split {}", r.seed, r.benchmark, r.behaviour, r.split);
            println!(
                "object {} ({}), {:.3} x {:.3} x {:.3} m, {:.3} kg, friction {:.2}, {} vertices, {} triangles, {} convex parts",
                r.object.name,
                r.object.family,
                r.object.dimensions[0],
                r.object.dimensions[1],
                r.object.dimensions[2],
                r.object.mass,
                r.object.friction,
                r.object.mesh_vertices,
                r.object.mesh_triangles,
                r.object.convex_parts
            );
            let fingers: Vec<&str> = h2r_sim::hand::FINGERS
                .iter()
                .zip(r.hand.finger_contacts)
                .filter(|(_, c)| *c)
                .map(|(n, _)| *n)
                .collect();
            println!(
                "hand {} (scale {:.2}), touching with {}",
                r.hand.side,
                r.hand.scale,
                fingers.join(", ")
            );
            println!("{} segments, {:.2} s of motion:", r.segments.len(), r.duration_s);
            for (i, s) in r.segments.iter().enumerate() {
                println!(
                    "  {i}: {:5.2}-{:5.2} s  {:.3} m at {:.3} m/s, turning {:.2} rad/s",
                    s.start_time, s.end_time, s.length, s.speed, s.angular_speed
                );
            }
            println!(
                "{} samples every {} s (use --format json for the poses)",
                r.samples.times.len(),
                round(r.samples.dt, 6)
            );
            Ok(())
        }
    }
}
