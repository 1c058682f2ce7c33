//! `h2r grasps --object N`: an object's parallel-jaw grasp set.

use anyhow::Context;
use h2r_sim::grasps::grasp_set;
use h2r_sim::math::pose_to_array;
use h2r_sim::scene::Preset;
use serde::Serialize;

use crate::output::{Format, print_json};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Object index inside the preset's object set.
    #[arg(long)]
    object: u64,
    #[arg(long, default_value = "t0")]
    benchmark: String,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
    #[command(flatten)]
    objects: super::ObjectArgs,
}

#[derive(Serialize)]
struct GraspOut {
    /// panda_hand in the object frame, [x, y, z, qx, qy, qz, qw].
    pose: [f64; 7],
    width: f64,
    score: f64,
}

#[derive(Serialize)]
struct Report {
    object: u64,
    family: &'static str,
    benchmark: String,
    count: usize,
    samples: usize,
    grasps: Vec<GraspOut>,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let preset = Preset::by_name(&a.benchmark).with_context(|| format!("--benchmark {}", a.benchmark))?;
    if a.object >= preset.num_objects {
        anyhow::bail!(
            "--object {}: preset '{}' has objects 0..{}",
            a.object,
            preset.name,
            preset.num_objects
        );
    }
    let object = a.objects.source()?.object(a.object);
    let set = grasp_set(&object);
    let rep = Report {
        object: a.object,
        family: object.family.name(),
        benchmark: preset.name.clone(),
        count: set.grasps.len(),
        samples: set.samples,
        grasps: set
            .grasps
            .iter()
            .map(|g| GraspOut { pose: pose_to_array(&g.pose), width: g.width, score: g.score })
            .collect(),
    };
    match a.format {
        Format::Json => print_json(&rep),
        Format::Text => {
            println!(
                "object {} ({}): {} grasps from {} samples",
                rep.object, rep.family, rep.count, rep.samples
            );
            for (i, g) in rep.grasps.iter().take(10).enumerate() {
                println!(
                    "  {i:>3}: score {:.3}  width {:.4} m  at ({:.4}, {:.4}, {:.4})",
                    g.score, g.width, g.pose[0], g.pose[1], g.pose[2]
                );
            }
            if rep.count > 10 {
                println!("  ... (use --format json for all)");
            }
            Ok(())
        }
    }
}
