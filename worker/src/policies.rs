//! Policies by name, with the parameters a campaign carries.

use h2r_sim::expert::{Expert, Variant};
use h2r_sim::policy::{Idle, Policy};
use h2r_sim::scripted::ScriptedGrasp;

/// The policy called `name`, configured by `params` (a JSON object: the expert's parameters,
/// missing ones at their defaults), and the parameters as recorded.
pub fn make_policy(name: &str, params: &str) -> Result<(Box<dyn Policy>, String), CampaignError> {
    if let Some(variant) = Variant::parse(name) {
        let params = expert_params(variant, params)?;
        let json = serde_json::to_string(&params).map_err(|e| CampaignError::Params(e.to_string()))?;
        return Ok((Box::new(Expert::new(params)), json));
    }
    match name {
        "scripted" => Ok((Box::new(ScriptedGrasp::default()), "{}".into())),
        "idle" => Ok((Box::new(Idle), "{}".into())),
        other => Err(CampaignError::UnknownPlanner(other.into())),
    }
}

pub use h2r_storage::campaign::{CampaignError, expert_params};
