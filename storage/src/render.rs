//! Clouds re-rendered from a record: a compact shard stores no clouds, and each step's is
//! rebuilt from the episode's object mesh (`/scene`), the hand's capsules and the camera's
//! configuration (`/episode/info`) and the step's poses (`/robot/state`), bit for bit what
//! the policy saw (see `h2r_sim::observer`).

use h2r_sim::config::SimConfig;
use h2r_sim::hand::{HandCapsule, Part};
use h2r_sim::observer::Observer;
use nalgebra::Point3;

use crate::record::{EpisodeInfo, Geometry, Step};

/// The hand's capsules as the episode info records them (hand frame).
fn capsules(info: &EpisodeInfo) -> Vec<HandCapsule> {
    let caps = info.hand.as_ref().map(|h| h.capsules.as_slice()).unwrap_or_default();
    // The camera labels every capsule "hand": which part each is does not matter to it.
    caps.iter()
        .map(|c| HandCapsule {
            a: Point3::new(c.ax, c.ay, c.az),
            b: Point3::new(c.bx, c.by, c.bz),
            radius: c.radius,
            part: Part::Palm,
        })
        .collect()
}

/// Fills every step's cloud (steps in order), or says what the record lacks for it.
pub fn render_clouds(
    info: &EpisodeInfo,
    geometry: Option<&Geometry>,
    steps: &mut [Step],
) -> Result<(), String> {
    let geometry = geometry.ok_or("no object geometry on /scene to re-render clouds from")?;
    let caps = capsules(info);
    if caps.is_empty() {
        return Err("no hand capsules in the episode info to re-render clouds from".into());
    }
    let config: SimConfig = serde_json::from_str(&info.sim_config_json)
        .map_err(|e| format!("the episode's simulator configuration does not parse: {e}"))?;
    let mut observer = Observer::new(&geometry.object, caps, config.camera, info.scene_id)
        .map_err(|e| format!("cannot re-render clouds: {e}"))?;
    for s in steps {
        s.cloud = observer.observe(s.step, &s.ee_pose, &s.object_pose, &s.hand_pose);
    }
    Ok(())
}
