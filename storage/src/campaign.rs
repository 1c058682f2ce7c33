//! A campaign: which seeds to run with which preset and planner, and the one check of a spec
//! that the CLI, the coordinator and `index rebuild` all apply.

use h2r_sim::expert::{ExpertParams, Variant};
use h2r_sim::scene::Preset;
use serde::{Deserialize, Serialize};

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
}

/// Checks a campaign name: 1 to 128 bytes of letters, digits, '-', '_' and '.', starting with a
/// letter or a digit, so that it is always one safe path component (never `.` or `..`).
pub fn check_name(name: &str) -> Result<(), String> {
    if name.is_empty() || name.len() > MAX_NAME_BYTES {
        return Err(format!("campaign name must be 1 to {MAX_NAME_BYTES} characters"));
    }
    if !name.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)) {
        return Err(format!("campaign name '{name}': only letters, digits, '-', '_' and '.'"));
    }
    if !name.starts_with(|c: char| c.is_ascii_alphanumeric()) {
        return Err(format!("campaign name '{name}': must start with a letter or a digit"));
    }
    Ok(())
}

/// The expert's parameters for `variant`: the defaults, overridden by the keys of `params` (a
/// JSON object; an unknown key is an error).
pub fn expert_params(variant: Variant, params: &str) -> Result<ExpertParams, String> {
    let mut p =
        serde_json::to_value(ExpertParams { variant, ..Default::default() }).map_err(|e| e.to_string())?;
    let given: serde_json::Value = serde_json::from_str(if params.trim().is_empty() { "{}" } else { params })
        .map_err(|e| format!("planner parameters: {e}"))?;
    let Some(given) = given.as_object() else {
        return Err("planner parameters: expected a JSON object".into());
    };
    for (k, v) in given {
        if p.get(k).is_none() {
            return Err(format!("planner parameters: unknown key '{k}'"));
        }
        p[k] = v.clone();
    }
    p["variant"] = serde_json::to_value(variant).map_err(|e| e.to_string())?;
    serde_json::from_value(p).map_err(|e| format!("planner parameters: {e}"))
}

/// Checks a planner name and its parameters: a known planner, a JSON object of at most
/// [`MAX_PLANNER_PARAMS_BYTES`], and for the expert only keys it knows with values it accepts.
pub fn check_planner(planner: &str, params: &str) -> Result<(), String> {
    if params.len() > MAX_PLANNER_PARAMS_BYTES {
        return Err(format!(
            "planner parameters: {} bytes, at most {MAX_PLANNER_PARAMS_BYTES}",
            params.len()
        ));
    }
    if let Some(variant) = Variant::parse(planner) {
        return expert_params(variant, params).map(|_| ());
    }
    if !PLANNERS.contains(&planner) {
        return Err(format!("unknown planner '{planner}' (known: {})", PLANNERS.join(", ")));
    }
    let v: serde_json::Value = serde_json::from_str(if params.trim().is_empty() { "{}" } else { params })
        .map_err(|e| format!("planner parameters: {e}"))?;
    match v.as_object() {
        Some(o) if o.is_empty() => Ok(()),
        Some(o) => Err(format!(
            "planner parameters: '{planner}' takes none, got '{}'",
            o.keys().next().map(String::as_str).unwrap_or_default()
        )),
        None => Err("planner parameters: expected a JSON object".into()),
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
    pub fn validate_shape(&self) -> Result<(), String> {
        check_name(&self.name)?;
        if self.seed_end <= self.seed_start {
            return Err(format!("seed range {}..{} is empty", self.seed_start, self.seed_end));
        }
        if self.unit_size == 0 || self.unit_size > 100_000 {
            return Err(format!("unit size {} must be 1 to 100000", self.unit_size));
        }
        if self.seed_end > i64::MAX as u64 {
            return Err(format!("seed {} is too large", self.seed_end));
        }
        Ok(())
    }

    /// The whole check: the shape, a known preset whose scenes cover the seed range, and a
    /// known planner with parameters it accepts. The CLI, the coordinator and rebuild share it.
    pub fn validate(&self) -> Result<(), String> {
        self.validate_shape()?;
        let preset = Preset::by_name(&self.preset).map_err(|e| e.to_string())?;
        if self.seed_end > preset.num_scenes() {
            return Err(format!(
                "seed range {}..{}: preset '{}' has scenes 0..{}",
                self.seed_start,
                self.seed_end,
                self.preset,
                preset.num_scenes()
            ));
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
        assert!(s.validate().unwrap_err().contains("unknown key 'no_such_key'"));
        s.planner_params = format!(r#"{{"x": "{}"}}"#, "y".repeat(MAX_PLANNER_PARAMS_BYTES));
        assert!(s.validate().unwrap_err().contains("at most"));
        s.planner_params = r#"{"reach_check": false}"#.into();
        s.validate().unwrap();
        s.planner = "scripted".into();
        assert!(s.validate().unwrap_err().contains("takes none"));
        s.planner = "teleport".into();
        assert!(s.validate().unwrap_err().contains("unknown planner"));
    }

    #[test]
    fn seeds_must_lie_in_the_presets_scenes() {
        let mut s = spec("r");
        s.seed_end = 2_000_001;
        assert!(s.validate().unwrap_err().contains("scenes 0..2000000"));
        s.seed_end = 2_000_000;
        s.validate().unwrap();
        s.preset = "t9".into();
        assert!(s.validate().unwrap_err().contains("t9"));
    }
}
