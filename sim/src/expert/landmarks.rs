//! Landmarks of a trajectory: the moments the landmark planner plans towards. They are the
//! ends of the Bezier segments and the moments where the recent motion stops predicting the
//! future (a constant-velocity extrapolation misses by more than a threshold).

use crate::scene::Trajectory;

/// How landmarks are found.
#[derive(Clone, Debug)]
pub struct LandmarkParams {
    /// Sampling period of the scan (one action step).
    pub dt: f64,
    /// How far back the velocity is estimated, and how far ahead it is extrapolated.
    pub history: f64,
    pub horizon: f64,
    /// Extrapolation error that makes a landmark.
    pub threshold: f64,
    /// Use the segment ends (the paper's ablation "w/o endpoints" turns this off).
    pub endpoints: bool,
}

impl Default for LandmarkParams {
    fn default() -> Self {
        LandmarkParams { dt: 0.13, history: 0.39, horizon: 0.65, threshold: 0.05, endpoints: true }
    }
}

/// Landmark times in increasing order (the trajectory's end is always one).
pub fn landmarks(tr: &Trajectory, p: &LandmarkParams) -> Vec<f64> {
    let end = tr.duration();
    let mut out: Vec<f64> = if p.endpoints { tr.segment_ends() } else { vec![end] };
    let pos = |t: f64| tr.object_pose(t).translation.vector;
    let mut was_predictable = true;
    let mut t = p.history;
    while t + p.horizon <= end {
        let v = (pos(t) - pos(t - p.history)) / p.history;
        let predicted = pos(t) + v * p.horizon;
        let predictable = (predicted - pos(t + p.horizon)).norm() <= p.threshold;
        if was_predictable && !predictable {
            // The motion changes within the horizon: the landmark is where it stops being
            // predictable from here.
            out.push(t + p.horizon);
        }
        was_predictable = predictable;
        t += p.dt;
    }
    out.sort_by(f64::total_cmp);
    out.dedup_by(|a, b| (*a - *b).abs() < p.dt);
    out
}

/// The first landmark strictly after `t`, if any.
pub fn next_after(landmarks: &[f64], t: f64) -> Option<f64> {
    landmarks.iter().copied().find(|&l| l > t + 1e-9)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Preset, SceneIndex, synthesize_trajectory};

    #[test]
    fn segment_ends_are_landmarks() {
        let preset = Preset::by_name("t0").unwrap();
        for id in [3u64, 99, 12_345] {
            let tr = synthesize_trajectory(&preset, &SceneIndex::of(&preset, id).unwrap());
            let l = landmarks(&tr, &LandmarkParams::default());
            for e in tr.segment_ends() {
                assert!(l.iter().any(|x| (x - e).abs() < 0.13), "{e} missing from {l:?}");
            }
            assert!(l.windows(2).all(|w| w[0] < w[1]));
        }
    }

    #[test]
    fn a_straight_constant_speed_motion_has_no_extra_landmarks() {
        // One straight segment: the motion is perfectly predictable, only its end remains.
        let preset = Preset::by_name("t0").unwrap();
        let tr = synthesize_trajectory(&preset, &SceneIndex::of(&preset, 7).unwrap());
        let s = &tr.segments[0];
        let (a, b) = (s.start, s.end);
        let straight =
            crate::scene::Trajectory::straight(&a, &b, s.speed, &tr.object_pose(0.0).rotation).unwrap();
        let l = landmarks(&straight, &LandmarkParams::default());
        assert_eq!(l.len(), 1, "{l:?}");
        assert!((l[0] - straight.duration()).abs() < 1e-9);
    }

    #[test]
    fn next_landmark_is_strictly_later() {
        let l = [1.0, 2.0, 3.0];
        assert_eq!(next_after(&l, 0.5), Some(1.0));
        assert_eq!(next_after(&l, 1.0), Some(2.0));
        assert_eq!(next_after(&l, 3.0), None);
    }
}
