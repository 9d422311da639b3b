//! The batch signals the trust region reads, computed from the posterior and the ensemble.

use candle_core::{DType, Tensor};
use girl_traits::{
    drift, eig, rpl, DiagGaussian, DriftStats, EigEstimator, Error, Noise, Result, RplEstimator,
};
use serde::{Deserialize, Serialize};

/// Which estimators give EIG_t and RPL_t (see [`EigEstimator`] and [`RplEstimator`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SignalConfig {
    /// The EIG estimator (default: the Bhattacharyya lower bound).
    pub eig: EigEstimator,
    /// The RPL estimator (default: the variational upper bound).
    pub rpl: RplEstimator,
}

/// Per-position Δ_t, EIG_t and RPL_t over a batch, each `[...]` (the posterior's batch dims).
#[derive(Clone, Debug)]
pub struct Signals {
    /// Δ_t (eq:drift), the mean member KL; differentiable, it is the I-ELBO's KL term.
    pub drift: Tensor,
    /// EIG_t (eq:eig), computed without gradient.
    pub eig: Tensor,
    /// RPL_t (eq:rpl), computed without gradient.
    pub rpl: Tensor,
}

impl SignalConfig {
    /// Δ, EIG and RPL for a posterior `[..., D]` and prior members `[K, ..., D]`.
    ///
    /// EIG and RPL read detached copies: they steer δ, not the model's gradients.
    pub fn signals(
        &self,
        posterior: &DiagGaussian,
        members: &DiagGaussian,
        noise: &mut Noise,
    ) -> Result<Signals> {
        let d = drift(posterior, members)?;
        let (q, m) = (posterior.detach(), members.detach());
        Ok(Signals {
            drift: d,
            eig: eig(&m, self.eig, noise)?,
            rpl: rpl(&q, &m, self.rpl, noise)?,
        })
    }
}

fn flat(t: &Tensor) -> Result<Vec<f64>> {
    Ok(t.detach()
        .flatten_all()?
        .to_dtype(DType::F64)?
        .to_vec1::<f64>()?)
}

impl Signals {
    /// Batch means as [`DriftStats`].
    pub fn stats(&self, env_step: u64) -> Result<DriftStats> {
        DriftStats::from_tensors(&self.drift.detach(), &self.eig, &self.rpl, env_step)
    }

    /// Means per task, for positions labelled with `task_of[i] < tasks`; `None` for tasks with
    /// no position in the batch.
    pub fn stats_per_task(
        &self,
        task_of: &[usize],
        tasks: usize,
        env_step: u64,
    ) -> Result<Vec<Option<DriftStats>>> {
        let (d, e, r) = (flat(&self.drift)?, flat(&self.eig)?, flat(&self.rpl)?);
        if task_of.len() != d.len() {
            return Err(Error::shape("task labels", d.len(), task_of.len()));
        }
        let mut acc = vec![(0.0, 0.0, 0.0, 0usize); tasks];
        for (i, &t) in task_of.iter().enumerate() {
            let a = acc
                .get_mut(t)
                .ok_or(Error::TaskOutOfRange { task: t, tasks })?;
            a.0 += d[i];
            a.1 += e[i];
            a.2 += r[i];
            a.3 += 1;
        }
        Ok(acc
            .into_iter()
            .map(|(d, e, r, n)| {
                (n > 0).then(|| {
                    let n = n as f64;
                    DriftStats {
                        drift: d / n,
                        eig: e / n,
                        rpl: r / n,
                        env_step,
                    }
                })
            })
            .collect())
    }
}
