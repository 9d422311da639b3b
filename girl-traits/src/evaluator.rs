//! Evaluators: episodes or runs → named metrics.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::{ensure_finite, Error, Result};

/// Named scalar metrics, sorted by name.
pub type Metrics = BTreeMap<String, f64>;

/// Turns some input (episodes, score matrices, rollouts) into metrics.
pub trait Evaluator {
    /// What the evaluator reads.
    type Input: ?Sized;
    /// Computes the metrics.
    fn evaluate(&self, input: &Self::Input) -> Result<Metrics>;
}

/// One finished episode, as evaluators see it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    /// The undiscounted return.
    pub ret: f64,
    /// The number of steps.
    pub length: usize,
    /// Whether the task was solved, where the env says.
    pub success: Option<bool>,
    /// The task index in multi-task runs.
    pub task: Option<usize>,
}

/// The trivial evaluator: mean return, mean length, and the success rate when every episode
/// reports success.
#[derive(Clone, Copy, Debug, Default)]
pub struct MeanReturn;

impl Evaluator for MeanReturn {
    type Input = [Episode];

    fn evaluate(&self, episodes: &[Episode]) -> Result<Metrics> {
        if episodes.is_empty() {
            return Err(Error::invalid("episodes", "no episodes to evaluate"));
        }
        let n = episodes.len() as f64;
        let mut sum = 0.0;
        for e in episodes {
            sum += ensure_finite("episode return", e.ret)?;
        }
        let mut m = Metrics::new();
        m.insert("episodes".into(), n);
        m.insert("mean_return".into(), sum / n);
        m.insert(
            "mean_length".into(),
            episodes.iter().map(|e| e.length as f64).sum::<f64>() / n,
        );
        if let Some(successes) = episodes
            .iter()
            .map(|e| e.success)
            .collect::<Option<Vec<bool>>>()
        {
            let s = successes.iter().filter(|s| **s).count() as f64;
            m.insert("success_rate".into(), s / n);
        }
        Ok(m)
    }
}
