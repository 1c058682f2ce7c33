//! A campaign: which seeds to run with which preset and planner, and the one check of a spec
//! that the CLI, the coordinator and `index rebuild` all apply.

use h2r_sim::expert::{ExpertParams, Variant};
use h2r_sim::scene::{Preset, PresetError};
use serde::{Deserialize, Serialize};

use crate::record::Observations;

/// Why a campaign spec is refused; the message names the field.
#[derive(Debug, thiserror::Error)]
pub enum CampaignError {
    #[error("campaign name must be 1 to {MAX_NAME_BYTES} characters")]
    NameLength,
    #[error("campaign name '{0}': only letters, digits, '-', '_' and '.'")]
    NameCharacters(String),
    #[error("campaign name '{0}': must start with a letter or a digit")]
    NameStart(String),
    #[error("seed range {0}..{1} is empty")]
    EmptySeeds(u64, u64),
    #[error("seed {0} is too large")]
    SeedTooLarge(u64),
    #[error("unit size {0} must be 1 to 100000")]
    UnitSize(u64),
    #[error(transparent)]
    Preset(#[from] PresetError),
    #[error("seed range {start}..{end}: preset '{preset}' has scenes 0..{scenes}")]
    SeedsPastPreset { start: u64, end: u64, preset: String, scenes: u64 },
    #[error("unknown planner '{0}' (known: {known})", known = PLANNERS.join(", "))]
    UnknownPlanner(String),
    #[error("planner parameters: {0}")]
    Params(String),
}

/// Longest campaign name, in bytes.
pub const MAX_NAME_BYTES: usize = 128;
/// Largest planner-parameter JSON a campaign may carry, in bytes: every lease and every
/// campaign listing carries it, so it is bounded far below gRPC's message limit.
pub const MAX_PLANNER_PARAMS_BYTES: usize = 64 << 10;
/// Every planner a campaign can name.
pub const PLANNERS: [&str; 7] =
    ["landmark", "dense", "destination", "dense-foresight", "sparse", "scripted", "idle"];

/// What a campaign runs; the coordinator splits `seed_start..seed_end` into units of
/// `unit_size` seeds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CampaignSpec {
    pub name: String,
    pub preset: String,
    pub planner: String,
    /// The planner's parameters as JSON.
    pub planner_params: String,
    pub seed_start: u64,
    /// Exclusive.
    pub seed_end: u64,
    pub unit_size: u64,
    /// Whether its shards store the clouds (`full`) or leave them to be re-rendered
    /// (`compact`, the default). Specs from before the choice were full.
    #[serde(default = "Observations::legacy")]
    pub observations: Observations,
}

/// Checks a campaign name: 1 to 128 bytes of letters, digits, '-', '_' and '.', starting with a
/// letter or a digit, so that it is always one safe path component (never `.` or `..`).
pub fn check_name(name: &str) -> Result<(), CampaignError> {
    if name.is_empty() || name.len() > MAX_NAME_BYTES {
        return Err(CampaignError::NameLength);
    }
    if !name.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)) {
        return Err(CampaignError::NameCharacters(name.into()));
    }
    if !name.starts_with(|c: char| c.is_ascii_alphanumeric()) {
        return Err(CampaignError::NameStart(name.into()));
    }
    Ok(())
}

/// The expert's parameters for `variant`: the defaults, overridden by the keys of `params` (a
/// JSON object; an unknown key is an error).
pub fn expert_params(variant: Variant, params: &str) -> Result<ExpertParams, CampaignError> {
    let bad = |e: &dyn std::fmt::Display| CampaignError::Params(e.to_string());
    let mut p = serde_json::to_value(ExpertParams { variant, ..Default::default() }).map_err(|e| bad(&e))?;
    let given: serde_json::Value =
        serde_json::from_str(if params.trim().is_empty() { "{}" } else { params }).map_err(|e| bad(&e))?;
    let Some(given) = given.as_object() else {
        return Err(bad(&"expected a JSON object"));
    };
    for (k, v) in given {
        if p.get(k).is_none() {
            return Err(bad(&format!("unknown key '{k}'")));
        }
        p[k] = v.clone();
    }
    p["variant"] = serde_json::to_value(variant).map_err(|e| bad(&e))?;
    serde_json::from_value(p).map_err(|e| bad(&e))
}

/// Checks a planner name and its parameters: a known planner, a JSON object of at most
/// [`MAX_PLANNER_PARAMS_BYTES`], and for the expert only keys it knows with values it accepts.
pub fn check_planner(planner: &str, params: &str) -> Result<(), CampaignError> {
    if params.len() > MAX_PLANNER_PARAMS_BYTES {
        return Err(CampaignError::Params(format!(
            "{} bytes, at most {MAX_PLANNER_PARAMS_BYTES}",
            params.len()
        )));
    }
    if let Some(variant) = Variant::parse(planner) {
        return expert_params(variant, params).map(|_| ());
    }
    if !PLANNERS.contains(&planner) {
        return Err(CampaignError::UnknownPlanner(planner.into()));
    }
    let v: serde_json::Value = serde_json::from_str(if params.trim().is_empty() { "{}" } else { params })
        .map_err(|e| CampaignError::Params(e.to_string()))?;
    match v.as_object() {
        Some(o) if o.is_empty() => Ok(()),
        Some(o) => Err(CampaignError::Params(format!(
            "'{planner}' takes none, got '{}'",
            o.keys().next().map(String::as_str).unwrap_or_default()
        ))),
        None => Err(CampaignError::Params("expected a JSON object".into())),
    }
}

impl CampaignSpec {
    pub fn seeds(&self) -> u64 {
        self.seed_end.saturating_sub(self.seed_start)
    }

    pub fn units(&self) -> u64 {
        self.seeds().div_ceil(self.unit_size.max(1))
    }

    /// The seeds of unit `u`.
    pub fn unit_seeds(&self, u: u64) -> std::ops::Range<u64> {
        let start = self.seed_start + u * self.unit_size;
        start..(start + self.unit_size).min(self.seed_end)
    }

    /// Checks names and ranges only (what a recorded spec must satisfy to be used as a path
    /// and a unit table); the message names the field.
    pub fn validate_shape(&self) -> Result<(), CampaignError> {
        check_name(&self.name)?;
        if self.seed_end <= self.seed_start {
            return Err(CampaignError::EmptySeeds(self.seed_start, self.seed_end));
        }
        if self.unit_size == 0 || self.unit_size > 100_000 {
            return Err(CampaignError::UnitSize(self.unit_size));
        }
        if self.seed_end > i64::MAX as u64 {
            return Err(CampaignError::SeedTooLarge(self.seed_end));
        }
        Ok(())
    }

    /// The whole check: the shape, a known preset whose scenes cover the seed range, and a
    /// known planner with parameters it accepts. The CLI, the coordinator and rebuild share it.
    pub fn validate(&self) -> Result<(), CampaignError> {
        self.validate_shape()?;
        let preset = Preset::by_name(&self.preset)?;
        if self.seed_end > preset.num_scenes() {
            return Err(CampaignError::SeedsPastPreset {
                start: self.seed_start,
                end: self.seed_end,
                preset: self.preset.clone(),
                scenes: preset.num_scenes(),
            });
        }
        check_planner(&self.planner, &self.planner_params)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(name: &str) -> CampaignSpec {
        CampaignSpec {
            name: name.into(),
            preset: "t0".into(),
            planner: "landmark".into(),
            planner_params: "{}".into(),
            seed_start: 0,
            seed_end: 10,
            unit_size: 2,
            observations: Default::default(),
        }
    }

    #[test]
    fn names_are_one_safe_path_component() {
        for bad in [".", "..", "...", ".hidden", "-x", "_x", "a/b", "a\\b", "", "a b", "é"] {
            assert!(spec(bad).validate().is_err(), "{bad:?} must be refused");
            assert!(check_name(bad).is_err());
        }
        for good in ["a", "0", "e2e", "run.1", "a..b", "A_b-c.d"] {
            spec(good).validate().unwrap();
        }
        assert!(check_name(&"a".repeat(129)).is_err());
    }

    #[test]
    fn planner_parameters_are_bounded_and_checked() {
        let mut s = spec("p");
        s.planner_params = r#"{"no_such_key": 1}"#.into();
        assert!(s.validate().unwrap_err().to_string().contains("unknown key 'no_such_key'"));
        s.planner_params = format!(r#"{{"x": "{}"}}"#, "y".repeat(MAX_PLANNER_PARAMS_BYTES));
        assert!(s.validate().unwrap_err().to_string().contains("at most"));
        s.planner_params = r#"{"reach_check": false}"#.into();
        s.validate().unwrap();
        s.planner = "scripted".into();
        assert!(s.validate().unwrap_err().to_string().contains("takes none"));
        s.planner = "teleport".into();
        assert!(s.validate().unwrap_err().to_string().contains("unknown planner"));
    }

    #[test]
    fn seeds_must_lie_in_the_presets_scenes() {
        let mut s = spec("r");
        s.seed_end = 2_000_001;
        assert!(s.validate().unwrap_err().to_string().contains("scenes 0..2000000"));
        s.seed_end = 2_000_000;
        s.validate().unwrap();
        s.preset = "t9".into();
        assert!(s.validate().unwrap_err().to_string().contains("t9"));
    }
}
