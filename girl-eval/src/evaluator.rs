//! An aggregate evaluator over a score matrix.

use std::collections::BTreeMap;

use crate::bootstrap::Bootstrap;
use crate::error::Result;
use crate::metrics::Aggregate;
use crate::scores::ScoreMatrix;

/// Computes aggregates (and optionally their intervals) of one method's score matrix as a flat
/// metric map: `iqm`, `median`, ... and, with a bootstrap, `iqm_lo`, `iqm_hi`, ...
#[derive(Clone, Debug)]
pub struct AggregateEvaluator {
    /// The aggregates to compute.
    pub aggregates: Vec<Aggregate>,
    /// Intervals from this bootstrap, or point estimates only when `None`.
    pub bootstrap: Option<Bootstrap>,
}

impl Default for AggregateEvaluator {
    fn default() -> Self {
        Self {
            aggregates: Aggregate::ALL.to_vec(),
            bootstrap: None,
        }
    }
}

impl AggregateEvaluator {
    /// The metrics of `scores`.
    ///
    /// ```
    /// use girl_eval::{AggregateEvaluator, ScoreMatrix};
    /// let m = ScoreMatrix::from_rows(&[vec![0.0, 1.0], vec![2.0, 3.0]]).unwrap();
    /// let metrics = AggregateEvaluator::default().metrics(&m).unwrap();
    /// assert_eq!(metrics["iqm"], 1.5);
    /// ```
    ///
    /// # Errors
    /// Bootstrap errors (invalid settings, BCa not defined).
    pub fn metrics(&self, scores: &ScoreMatrix) -> Result<BTreeMap<String, f64>> {
        let mut out = BTreeMap::new();
        match &self.bootstrap {
            None => {
                for a in &self.aggregates {
                    out.insert(a.key().to_string(), a.compute(scores));
                }
            }
            Some(bs) => {
                for (a, ci) in
                    self.aggregates
                        .iter()
                        .zip(bs.aggregates(scores, &self.aggregates, 0)?)
                {
                    out.insert(a.key().to_string(), ci.point);
                    out.insert(format!("{}_lo", a.key()), ci.lo);
                    out.insert(format!("{}_hi", a.key()), ci.hi);
                }
            }
        }
        Ok(out)
    }
}

impl girl_traits::Evaluator for AggregateEvaluator {
    type Input = ScoreMatrix;

    /// ```
    /// use girl_eval::{AggregateEvaluator, ScoreMatrix};
    /// use girl_traits::Evaluator;
    /// let m = ScoreMatrix::from_rows(&[vec![0.0, 1.0], vec![2.0, 3.0]]).unwrap();
    /// assert_eq!(AggregateEvaluator::default().evaluate(&m).unwrap()["median"], 1.5);
    /// ```
    fn evaluate(&self, input: &ScoreMatrix) -> girl_traits::Result<girl_traits::Metrics> {
        self.metrics(input)
            .map_err(|e| girl_traits::Error::external("girl-eval aggregate evaluator", e))
    }
}
