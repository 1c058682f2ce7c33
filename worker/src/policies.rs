//! Policies by name, with the parameters a campaign carries.

use h2r_sim::expert::{Expert, ExpertParams, Variant};
use h2r_sim::policy::{Idle, Policy};
use h2r_sim::scripted::ScriptedGrasp;

/// The policy called `name`, configured by `params` (a JSON object: the expert's parameters,
/// missing ones at their defaults), and the parameters as recorded.
pub fn make_policy(name: &str, params: &str) -> Result<(Box<dyn Policy>, String), String> {
    if let Some(variant) = Variant::parse(name) {
        let params = expert_params(variant, params)?;
        let json = serde_json::to_string(&params).map_err(|e| e.to_string())?;
        return Ok((Box::new(Expert::new(params)), json));
    }
    match name {
        "scripted" => Ok((Box::new(ScriptedGrasp::default()), "{}".into())),
        "idle" => Ok((Box::new(Idle), "{}".into())),
        other => Err(format!(
            "unknown planner '{other}' (known: landmark, dense, destination, dense-foresight, sparse, scripted, idle)"
        )),
    }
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
