//! Learning curves: an aggregate (IQM by default) at each training step, with stratified
//! bootstrap intervals, as rliable's sample-efficiency curves.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::bootstrap::{stream_of, Bootstrap};
use crate::error::{EvalError, Result};
use crate::metrics::Aggregate;
use crate::scores::{ScoreMatrix, ScoreSet};

/// The aggregate at one step, with its interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Training step (environment steps).
    pub step: f64,
    /// The aggregate on the original scores.
    pub point: f64,
    /// Lower end of the interval.
    pub lo: f64,
    /// Upper end of the interval.
    pub hi: f64,
}

/// Learning curves of several methods.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LearningCurves {
    /// The aggregate plotted.
    pub aggregate: Option<Aggregate>,
    /// Points by method, in increasing step.
    pub methods: BTreeMap<String, Vec<CurvePoint>>,
}

/// The curve of one method: `points[i] = (step, scores at that step)`.
///
/// # Errors
/// Invalid bootstrap settings; BCa where it is not defined.
pub fn learning_curve(
    points: &[(f64, ScoreMatrix)],
    aggregate: Aggregate,
    bootstrap: &Bootstrap,
    stream: u64,
) -> Result<Vec<CurvePoint>> {
    points
        .iter()
        .enumerate()
        .map(|(i, (step, m))| {
            let ci = bootstrap.aggregates(m, &[aggregate], stream.wrapping_add(i as u64))?[0];
            Ok(CurvePoint {
                step: *step,
                point: ci.point,
                lo: ci.lo,
                hi: ci.hi,
            })
        })
        .collect()
}

/// Learning curves from JSON `{"METHOD": {"STEP": {"TASK": [runs...]}}}`.
///
/// # Errors
/// Malformed JSON, a step that is not a number, and everything [`ScoreSet`] rejects.
pub fn learning_curves_from_json(
    text: &str,
    aggregate: Aggregate,
    bootstrap: &Bootstrap,
) -> Result<LearningCurves> {
    let raw: BTreeMap<String, BTreeMap<String, serde_json::Value>> = serde_json::from_str(text)?;
    let mut out = LearningCurves {
        aggregate: Some(aggregate),
        methods: BTreeMap::new(),
    };
    for (method, steps) in raw {
        let mut points = Vec::with_capacity(steps.len());
        for (step, tasks) in steps {
            let s: f64 = step.trim().parse().map_err(|_| {
                EvalError::InvalidParameter(format!("step `{step}` is not a number"))
                    .in_method(&method)
            })?;
            let one = serde_json::json!({ method.clone(): tasks });
            let set = ScoreSet::from_json_str(&one.to_string())?;
            points.push((s, set.get(&method)?.clone()));
        }
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
        let curve = learning_curve(&points, aggregate, bootstrap, stream_of(&method))
            .map_err(|e| e.in_method(&method))?;
        out.methods.insert(method, curve);
    }
    Ok(out)
}
