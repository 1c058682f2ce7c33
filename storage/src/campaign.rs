//! A campaign: which seeds to run with which preset and planner.

use serde::{Deserialize, Serialize};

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

    /// Checks names and ranges; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.name.is_empty() || self.name.len() > 128 {
            return Err("campaign name must be 1 to 128 characters".into());
        }
        if !self.name.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)) {
            return Err(format!("campaign name '{}': only letters, digits, '-', '_' and '.'", self.name));
        }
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
}
