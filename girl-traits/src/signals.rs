//! The batch signals the trust region reads, computed from the posterior and the ensemble.

use crate::{
    drift, eig, rpl, DiagGaussian, DriftStats, EigEstimator, Error, Noise, Result, RplEstimator,
};
use candle_core::{DType, Tensor};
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
        self.signals_given_drift(d, posterior, members, noise)
    }

    /// [`SignalConfig::signals`] with Δ_t computed by the caller (a model with its own fused
    /// KL); only EIG and RPL are computed here.
    pub fn signals_given_drift(
        &self,
        drift: Tensor,
        posterior: &DiagGaussian,
        members: &DiagGaussian,
        noise: &mut Noise,
    ) -> Result<Signals> {
        let (q, m) = (posterior.detach(), members.detach());
        if self.eig == EigEstimator::Bhattacharyya && self.rpl == RplEstimator::Variational {
            if let Some((eig, rpl)) = closed_form_cpu(&q, &m)? {
                return Ok(Signals { drift, eig, rpl });
            }
        }
        Ok(Signals {
            drift,
            eig: eig(&m, self.eig, noise)?,
            rpl: rpl(&q, &m, self.rpl, noise)?,
        })
    }
}

/// The default estimators (Bhattacharyya EIG, variational RPL) in one pass over contiguous f32
/// CPU tensors, per position: the K member KLs from q for RPL and the K(K−1)/2 Bhattacharyya
/// distances for EIG, with `ln σ` computed once per member. The tensor path runs some 40 ops
/// over `[K, K, N, D]` and `[K, N, D]`; `None` for other tensors. A unit test checks both agree.
fn closed_form_cpu(q: &DiagGaussian, m: &DiagGaussian) -> Result<Option<(Tensor, Tensor)>> {
    let md = m.mean().dims().to_vec();
    let pd = q.mean().dims().to_vec();
    if md.len() != pd.len() + 1 || md[1..] != pd[..] || pd.is_empty() {
        return Ok(None);
    }
    let all = [q.mean(), q.std(), m.mean(), m.std()];
    if all
        .iter()
        .any(|t| !t.device().is_cpu() || t.dtype() != DType::F32)
    {
        return Ok(None);
    }
    let (k, d) = (md[0], pd[pd.len() - 1]);
    let n = q.mean().elem_count() / d.max(1);
    if k == 0 || d == 0 {
        return Ok(None);
    }
    let [qm, qs, mm, ms] = all.map(|t| t.flatten_all().and_then(|t| t.to_vec1::<f32>()));
    let (qm, qs, mm, ms) = (qm?, qs?, mm?, ms?);
    let ln_k = (k as f64).ln();
    let mut eig = vec![0f32; n];
    let mut rpl = vec![0f32; n];
    let mut log_s = vec![0f64; k * d];
    let mut dist = vec![0f64; k * k];
    let mut terms = vec![0f64; k];
    for i in 0..n {
        let at = |t: &[f32], member: usize, j: usize| t[(member * n + i) * d + j] as f64;
        for a in 0..k {
            for j in 0..d {
                log_s[a * d + j] = at(&ms, a, j).ln();
            }
        }
        // RPL = −(logsumexp_k(−KL(q ‖ p_k)) − ln K)
        for (a, term) in terms.iter_mut().enumerate() {
            let mut kl = 0.0;
            for j in 0..d {
                let (mq, sq) = (qm[i * d + j] as f64, qs[i * d + j] as f64);
                let (mp, sp) = (at(&mm, a, j), at(&ms, a, j));
                let delta = mq - mp;
                kl +=
                    log_s[a * d + j] - sq.ln() + (sq * sq + delta * delta) / (2.0 * sp * sp) - 0.5;
            }
            *term = -kl;
        }
        rpl[i] = (ln_k - log_sum_exp(&terms)) as f32;
        // EIG = −(1/K) Σ_a logsumexp_b(−ln K − D_ab)
        for a in 0..k {
            dist[a * k + a] = 0.0;
            for b in a + 1..k {
                let mut db = 0.0;
                for j in 0..d {
                    let (sa, sb) = (at(&ms, a, j), at(&ms, b, j));
                    let s = 0.5 * (sa * sa + sb * sb);
                    let dm = at(&mm, a, j) - at(&mm, b, j);
                    db +=
                        dm * dm / (8.0 * s) + 0.5 * (s.ln() - log_s[a * d + j] - log_s[b * d + j]);
                }
                dist[a * k + b] = db;
                dist[b * k + a] = db;
            }
        }
        let mut total = 0.0;
        for a in 0..k {
            for (b, term) in terms.iter_mut().enumerate() {
                *term = -ln_k - dist[a * k + b];
            }
            total += log_sum_exp(&terms);
        }
        eig[i] = (-total / k as f64) as f32;
    }
    let (dev, batch) = (q.mean().device(), &pd[..pd.len() - 1]);
    Ok(Some((
        Tensor::from_vec(eig, batch, dev)?,
        Tensor::from_vec(rpl, batch, dev)?,
    )))
}

fn log_sum_exp(v: &[f64]) -> f64 {
    let max = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    if !max.is_finite() {
        return max;
    }
    max + v.iter().map(|x| (x - max).exp()).sum::<f64>().ln()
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

#[cfg(test)]
mod fast_path_tests {
    use candle_core::Device;

    use super::*;

    /// The one-pass CPU estimators equal the tensor estimators, for a batch with two batch dims.
    #[test]
    fn closed_form_matches_the_tensor_estimators() {
        let dev = Device::Cpu;
        let mut noise = Noise::new(4);
        let (k, b, t, d) = (4, 3, 5, 6);
        let pos = |shape: &[usize], noise: &mut Noise| {
            (noise.rand(shape, DType::F32, &dev).unwrap() + 0.1).unwrap()
        };
        let q = DiagGaussian::new(
            noise.randn((b, t, d), DType::F32, &dev).unwrap(),
            pos(&[b, t, d], &mut noise),
        )
        .unwrap();
        let m = DiagGaussian::new(
            noise.randn((k, b, t, d), DType::F32, &dev).unwrap(),
            pos(&[k, b, t, d], &mut noise),
        )
        .unwrap();
        let (fe, fr) = closed_form_cpu(&q, &m).unwrap().expect("fast path taken");
        let te = eig(&m, EigEstimator::Bhattacharyya, &mut noise).unwrap();
        let tr = rpl(&q, &m, RplEstimator::Variational, &mut noise).unwrap();
        assert_eq!(fe.dims(), te.dims());
        for (f, t) in [(fe, te), (fr, tr)] {
            let (f, t) = (flat(&f).unwrap(), flat(&t).unwrap());
            for (a, b) in f.iter().zip(&t) {
                assert!((a - b).abs() < 1e-4 * (1.0 + b.abs()), "{a} vs {b}");
            }
            assert!(t.iter().any(|v| v.abs() > 1e-3), "a non-trivial batch");
        }
        // f64 tensors take the tensor path
        let q64 = DiagGaussian::new(
            q.mean().to_dtype(DType::F64).unwrap(),
            q.std().to_dtype(DType::F64).unwrap(),
        )
        .unwrap();
        let m64 = DiagGaussian::new(
            m.mean().to_dtype(DType::F64).unwrap(),
            m.std().to_dtype(DType::F64).unwrap(),
        )
        .unwrap();
        assert!(closed_form_cpu(&q64, &m64).unwrap().is_none());
    }
}
