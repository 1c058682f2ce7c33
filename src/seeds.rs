//! Seed ranges (`A..B`, half-open) and how a split selects scenes.

use anyhow::{Context, bail};
use h2r_sim::scene::{Preset, Split};

/// Parses `A..B` (half-open, A < B).
pub fn parse_range(s: &str) -> anyhow::Result<std::ops::Range<u64>> {
    let Some((a, b)) = s.split_once("..") else {
        bail!("--seeds '{s}': expected A..B (half-open, e.g. 0..1000)");
    };
    let a: u64 =
        a.trim().parse().with_context(|| format!("--seeds '{s}': '{a}' is not a non-negative integer"))?;
    let b: u64 =
        b.trim().parse().with_context(|| format!("--seeds '{s}': '{b}' is not a non-negative integer"))?;
    if a >= b {
        bail!("--seeds '{s}': the range is empty (A must be less than B)");
    }
    Ok(a..b)
}

/// The scene ids a seed range stands for. Without a split, seeds are scene ids. With one,
/// seed i is the split's i-th scene, objects varying fastest (seed i uses object number
/// i mod (objects in the split) and trajectory i div (objects in the split)), so a short
/// range already spans many objects.
pub fn scene_ids(
    preset: &Preset,
    range: std::ops::Range<u64>,
    split: Option<Split>,
) -> anyhow::Result<Vec<u64>> {
    let ids: Vec<u64> = match split {
        None => range.collect(),
        Some(split) => {
            let offset = match split {
                Split::Train => None,
                Split::Val => Some(8),
                Split::Test => Some(9),
            };
            let per_split = match offset {
                Some(_) => preset.num_objects / 10,
                None => preset.num_objects / 10 * 8,
            };
            range
                .map(|i| {
                    let k = i % per_split;
                    let object = match offset {
                        Some(o) => 10 * k + o,
                        None => 10 * (k / 8) + k % 8,
                    };
                    object * preset.trajectories_per_object + i / per_split
                })
                .collect()
        }
    };
    if let Some(bad) = ids.iter().find(|&&id| id >= preset.num_scenes()) {
        bail!(
            "--seeds: scene {bad} is outside preset '{}' (valid ids: 0..{})",
            preset.name,
            preset.num_scenes()
        );
    }
    Ok(ids)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_parse_and_reject() {
        assert_eq!(parse_range("3..7").unwrap(), 3..7);
        assert!(parse_range("7..3").is_err());
        assert!(parse_range("a..3").is_err());
        assert!(parse_range("5").is_err());
    }

    #[test]
    fn split_selection_stays_in_the_split() {
        let p = Preset::by_name("t0").unwrap();
        for split in [Split::Train, Split::Val, Split::Test] {
            let ids = scene_ids(&p, 0..500, Some(split)).unwrap();
            let mut objects = std::collections::HashSet::new();
            for id in &ids {
                let o = id / p.trajectories_per_object;
                assert_eq!(Split::of_object(o), split);
                objects.insert(o);
            }
            assert_eq!(objects.len(), 500, "objects vary fastest");
        }
    }
}
