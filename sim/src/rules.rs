//! HandoverSim's outcomes and metrics (S, T, AS).

use serde::{Deserialize, Serialize};

/// How an episode ended, numbered as HandoverSim's status codes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    Success,
    HumanContact,
    ObjectDrop,
    Timeout,
}

impl Status {
    pub const ALL: [Status; 4] = [Status::Success, Status::HumanContact, Status::ObjectDrop, Status::Timeout];

    pub fn code(self) -> u8 {
        match self {
            Status::Success => 1,
            Status::HumanContact => 2,
            Status::ObjectDrop => 4,
            Status::Timeout => 8,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Status::Success => "success",
            Status::HumanContact => "human_contact",
            Status::ObjectDrop => "object_drop",
            Status::Timeout => "timeout",
        }
    }

    pub fn parse(s: &str) -> Option<Status> {
        Status::ALL.into_iter().find(|x| x.name() == s)
    }

    pub fn from_code(c: u8) -> Option<Status> {
        Status::ALL.into_iter().find(|x| x.code() == c)
    }
}

/// The end of an episode: its status and the physics frame at which it was decided.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    pub status: Status,
    /// 1-based physics frame (frame f ends at time f * dt).
    pub frame: u64,
}

/// S, T and AS over a set of episodes (HandoverSim's definitions).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    pub n: usize,
    /// Successes / N.
    pub success_rate: f64,
    /// Mean time to success over successful episodes, seconds (0 when none succeeded).
    pub mean_time_s: f64,
    /// (1/N) sum over successes of (F_max - f + 1) / F_max.
    pub average_success: f64,
    pub successes: usize,
    pub human_contact: usize,
    pub object_drop: usize,
    pub timeout: usize,
}

/// Metrics of outcomes with frames of `dt` seconds and an episode limit of `max_frames`.
pub fn metrics(outcomes: &[Outcome], dt: f64, max_frames: u64) -> Metrics {
    let n = outcomes.len();
    let count = |s: Status| outcomes.iter().filter(|o| o.status == s).count();
    let succ: Vec<&Outcome> = outcomes.iter().filter(|o| o.status == Status::Success).collect();
    let fmax = max_frames as f64;
    let sum_as: f64 = succ.iter().fold(0.0, |acc, o| acc + (fmax - o.frame as f64 + 1.0) / fmax);
    Metrics {
        n,
        success_rate: if n == 0 { 0.0 } else { succ.len() as f64 / n as f64 },
        mean_time_s: if succ.is_empty() {
            0.0
        } else {
            succ.iter().fold(0.0, |acc, o| acc + o.frame as f64 * dt) / succ.len() as f64
        },
        average_success: if n == 0 { 0.0 } else { sum_as / n as f64 },
        successes: succ.len(),
        human_contact: count(Status::HumanContact),
        object_drop: count(Status::ObjectDrop),
        timeout: count(Status::Timeout),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn as_matches_the_papers_check() {
        // S 41.43 % with T 6.01 s gives AS = 41.43 * (1 - 6.01 / 13) = 22.3.
        let n = 10_000;
        let succ = 4143;
        let frame = 6010;
        let outcomes: Vec<Outcome> = (0..n)
            .map(|i| {
                if i < succ {
                    Outcome { status: Status::Success, frame }
                } else {
                    Outcome { status: Status::Timeout, frame: 13_000 }
                }
            })
            .collect();
        let m = metrics(&outcomes, 0.001, 13_000);
        assert!((m.success_rate - 0.4143).abs() < 1e-12);
        assert!((m.mean_time_s - 6.01).abs() < 1e-9);
        assert!((100.0 * m.average_success - 22.3).abs() < 0.05, "{}", m.average_success);
        assert_eq!(m.timeout, n - succ);
    }

    #[test]
    fn no_success_is_plain_zero() {
        let m = metrics(&[Outcome { status: Status::Timeout, frame: 13_000 }], 0.001, 13_000);
        assert_eq!(m.average_success.to_bits(), 0f64.to_bits(), "not -0.0");
        assert_eq!(m.mean_time_s, 0.0);
    }

    #[test]
    fn codes_are_handoversims() {
        assert_eq!(Status::ALL.map(|s| s.code()), [1, 2, 4, 8]);
        assert_eq!(Status::from_code(4), Some(Status::ObjectDrop));
        assert_eq!(Status::parse("human_contact"), Some(Status::HumanContact));
    }
}
