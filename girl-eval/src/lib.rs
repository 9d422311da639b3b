//! `girl-eval`: rliable-grade evaluation for GIRL (sec:stats of the paper).
//!
//! * [`metrics`]: IQM (scipy's 25 % trimmed mean), median, mean, optimality gap, probability
//!   of improvement — the definitions of rliable's `metrics.py`.
//! * [`bootstrap`]: stratified bootstrap intervals (percentile and BCa, 50 000 resamples by
//!   default, seeded, parallel, identical for any thread count).
//! * [`profile`]: performance profiles with bootstrap bands.
//! * [`wilcoxon`]: two-tailed Wilcoxon signed-rank tests with Bonferroni correction.
//! * [`normalise`]: score normalisation with the paper's table of random/reference scores.
//! * [`drift`]: DFM(L) curves with bands and the phase-transition check.
//! * [`curves`]: learning curves with bands.
//! * [`report`] and [`plot`]: JSON, CSV, Markdown, SVG and PNG output.
//!
//! ```
//! use girl_eval::{Aggregate, Bootstrap, ScoreSet};
//! let set = ScoreSet::from_json_str(r#"{
//!     "girl":    {"cheetah": [0.9, 0.8, 0.85], "walker": [0.7, 0.75, 0.8]},
//!     "dreamer": {"cheetah": [0.6, 0.7, 0.65], "walker": [0.7, 0.6, 0.5]}
//! }"#).unwrap();
//! let bs = Bootstrap { reps: 1_000, seed: 7, ..Bootstrap::default() };
//! let report = girl_eval::report::aggregate_set(&set, &Aggregate::ALL, &bs).unwrap();
//! let iqm = report.methods["girl"]["iqm"];
//! assert!(iqm.lo <= iqm.point && iqm.point <= iqm.hi);
//! let pi = bs.probability_of_improvement(set.get("girl").unwrap(), set.get("dreamer").unwrap()).unwrap();
//! assert!(pi.point > 0.5);
//! ```

pub mod bootstrap;
pub mod curves;
pub mod drift;
mod error;
mod evaluator;
pub mod metrics;
pub mod normal;
pub mod normalise;
pub mod plot;
pub mod profile;
pub mod report;
pub mod scores;
pub mod wilcoxon;

pub use bootstrap::{Bootstrap, Interval, IntervalMethod};
pub use error::{EvalError, Result};
pub use evaluator::AggregateEvaluator;
pub use metrics::Aggregate;
pub use scores::{ScoreMatrix, ScoreSet};
