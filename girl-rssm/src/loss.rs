//! The objective: the I-ELBO (eq:lagrangian) with β from a trust region, and eq:full
//! `J_GIRL = J_I-ELBO − μ·L_cm` (eq:cm_loss), plus the semantic head's regression.

use candle_core::{DType, Tensor};
use girl_traits::Signals;
use girl_traits::{softplus, DiagGaussian, DriftStats, Noise, TrustRegion};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::fused::kl::member_kl;
use crate::model::{Posterior, Rssm, SequenceBatch};

/// Every term of one batch's loss, as scalar tensors (means over the B·T positions), so that each
/// can be differentiated on its own. The minimised loss is
/// `total = recon + w_r·reward + w_c·continuation + β·Δ + μ·consistency + w_s·semantic`, i.e.
/// `−J_GIRL` (per position) plus the semantic head's own regression.
#[derive(Clone, Debug)]
pub struct Loss {
    /// The minimised total.
    pub total: Tensor,
    /// `−log p_ω(o | h, z)` up to a constant: `½‖ô − o‖²` summed over observation dims.
    pub recon: Tensor,
    /// `−log p_η(r | h, z)` up to a constant: `½(r̂ − r)²`.
    pub reward: Tensor,
    /// Binary cross-entropy of the continue head against `1 − terminal`.
    pub continuation: Tensor,
    /// `E[Δ_t]`, the mean over members of `KL(q ‖ p_k)` (unweighted).
    pub drift: Tensor,
    /// `E[β·Δ_t]` with each sequence's β from the trust region.
    pub weighted_drift: Tensor,
    /// `L_cm = ‖f_ψ(z) − sg(c)‖²` (eq:cm_loss).
    pub consistency: Tensor,
    /// `‖Ψ(sg h) − sg(c)‖²`: the semantic head's regression on real pairs.
    pub semantic: Tensor,
    /// Per-position Δ_t, EIG_t, RPL_t, `[B, T]`.
    pub signals: Signals,
    /// The batch means of the signals, for the trust region.
    pub stats: DriftStats,
    /// Per-task means when the batch has tasks (index = task; `None` for absent tasks).
    pub per_task: Option<Vec<Option<DriftStats>>>,
    /// The posterior roll the loss was computed on.
    pub posterior: Posterior,
}

/// A batch's loss terms as numbers, for logs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LossMetrics {
    /// The minimised total.
    pub total: f64,
    /// Reconstruction NLL.
    pub recon: f64,
    /// Reward NLL.
    pub reward: f64,
    /// Continue BCE.
    pub continuation: f64,
    /// `E[Δ]`.
    pub drift: f64,
    /// `E[β·Δ]`.
    pub weighted_drift: f64,
    /// `L_cm`.
    pub consistency: f64,
    /// The semantic head's loss.
    pub semantic: f64,
    /// `J_I-ELBO` per position: `−recon − reward − E[β·Δ]` (constants dropped).
    pub i_elbo: f64,
    /// `J_GIRL = J_I-ELBO − μ·L_cm` per position.
    pub girl_objective: f64,
    /// Mean EIG.
    pub eig: f64,
    /// Mean RPL.
    pub rpl: f64,
}

fn scalar(t: &Tensor) -> Result<f64> {
    Ok(t.to_dtype(DType::F64)?.to_scalar::<f64>()?)
}

impl Loss {
    /// The terms as numbers.
    pub fn metrics(&self, mu: f64) -> Result<LossMetrics> {
        let (recon, reward, wd, cm) = (
            scalar(&self.recon)?,
            scalar(&self.reward)?,
            scalar(&self.weighted_drift)?,
            scalar(&self.consistency)?,
        );
        let i_elbo = -recon - reward - wd;
        Ok(LossMetrics {
            total: scalar(&self.total)?,
            recon,
            reward,
            continuation: scalar(&self.continuation)?,
            drift: scalar(&self.drift)?,
            weighted_drift: wd,
            consistency: cm,
            semantic: scalar(&self.semantic)?,
            i_elbo,
            girl_objective: i_elbo - mu * cm,
            eig: self.stats.eig,
            rpl: self.stats.rpl,
        })
    }
}

impl Rssm {
    /// The drift term the loss minimises, per position: KL balancing and free nats applied to
    /// `Δ = (1/K) Σ_k KL(q ‖ p_k)`. Its value equals `max(free_nats, Δ)` for any balance.
    fn balanced_drift(&self, q: &DiagGaussian, members: &DiagGaussian) -> Result<Tensor> {
        let l = &self.cfg.loss;
        let free = |d: Tensor| -> Result<Tensor> {
            if l.free_nats > 0.0 {
                Ok(d.maximum(l.free_nats)?)
            } else {
                Ok(d)
            }
        };
        let dynamics = free(member_kl(&q.detach(), members)?)?;
        if l.kl_balance >= 1.0 {
            return Ok(dynamics);
        }
        let representation = free(member_kl(q, &members.detach())?)?;
        Ok(((dynamics * l.kl_balance)? + (representation * (1.0 - l.kl_balance))?)?)
    }

    /// The loss of eq:full on a batch. β for sequence b is `trust.beta(task_b)` (task 0 without
    /// tasks). Every non-recurrent part (decoders, heads, the K prior members, Ψ, f_ψ) runs once
    /// over all B·T positions. `env_step` is recorded in the returned [`DriftStats`].
    pub fn loss(
        &self,
        batch: &SequenceBatch,
        trust: &dyn TrustRegion,
        env_step: u64,
        noise: &mut Noise,
    ) -> Result<Loss> {
        let (b, t) = self.check_batch(batch)?;
        let cfg = &self.cfg;
        let n = b * t;
        let post = self.observe_embedded(
            &self.embed(&batch.obs)?,
            &batch.actions,
            &batch.is_first,
            (b, t),
            noise,
        )?;
        let h = post.h.reshape((n, cfg.deter))?;
        let z = post.z.reshape((n, cfg.stoch))?;
        let feat = Tensor::cat(&[&h, &z], 1)?;

        let recon = self.recon_nll(&feat, &batch.obs)?;
        let r = batch.rewards.reshape(n)?;
        let reward = ((self.reward(&feat)? - r)?.sqr()? * 0.5)?;
        let logit = self.continue_logit(&feat)?;
        let cont_target = batch.terminal.reshape(n)?.affine(-1.0, 1.0)?;
        let continuation = (softplus(&logit)? - (logit * cont_target)?)?;

        let c = batch.grounding.reshape((n, cfg.d_g))?;
        let task_of: Option<Vec<usize>> = batch
            .tasks
            .as_ref()
            .map(|ts| ts.iter().flat_map(|&k| std::iter::repeat_n(k, t)).collect());
        // Ψ(sg h): the semantic head's regression below, and the prior's condition at the
        // positions that `loss.semantic_prior` gives to it
        let c_hat = self.semantic(&h.detach())?;
        let c_prior = if cfg.loss.semantic_prior > 0.0 {
            let rate = cfg.loss.semantic_prior;
            let m: Vec<f32> = (0..n)
                .map(|_| f32::from(u8::from(noise.rng().random::<f64>() < rate)))
                .collect();
            let m = Tensor::from_vec(m, (n, 1), &self.device)?;
            let keep = m.affine(-1.0, 1.0)?;
            (c.broadcast_mul(&keep)? + c_hat.detach().broadcast_mul(&m)?)?
        } else {
            c.clone()
        };
        let cond = self.condition(&c_prior, task_of.as_deref())?;
        let members = self.prior().members_at(&h, &cond)?; // [K, N, d]
        let q = post.dist.reshape_batch(&[n])?;
        let sig =
            cfg.loss
                .signals
                .signals_given_drift(member_kl(&q, &members)?, &q, &members, noise)?;

        let betas: Vec<f32> = match &batch.tasks {
            Some(ts) => ts
                .iter()
                .map(|&k| trust.beta(k).map(|x| x as f32))
                .collect::<girl_traits::Result<_>>()?,
            None => vec![trust.beta(0)? as f32; b],
        };
        for &beta in &betas {
            girl_traits::ensure_finite("β from the trust region", beta as f64)?;
        }
        let beta = Tensor::from_vec(betas, (b, 1), &self.device)?
            .broadcast_as((b, t))?
            .reshape(n)?;
        let weighted = (self.balanced_drift(&q, &members)? * beta)?;

        let c_sg = c.detach();
        let consistency = (self.project(&z)? - &c_sg)?.sqr()?.sum(1)?;
        let semantic = (c_hat - &c_sg)?.sqr()?.sum(1)?;

        let l = &cfg.loss;
        let per_pos = (((((&recon + (&reward * l.reward)?)?
            + (&continuation * l.continuation)?)?
            + &weighted)?
            + (&consistency * l.consistency)?)?
            + (&semantic * l.semantic)?)?;
        let signals = Signals {
            drift: sig.drift.reshape((b, t))?,
            eig: sig.eig.reshape((b, t))?,
            rpl: sig.rpl.reshape((b, t))?,
        };
        let stats = signals.stats(env_step)?;
        let per_task = match &task_of {
            Some(ts) => Some(signals.stats_per_task(ts, cfg.tasks, env_step)?),
            None => None,
        };
        Ok(Loss {
            total: per_pos.mean_all()?,
            recon: recon.mean_all()?,
            reward: reward.mean_all()?,
            continuation: continuation.mean_all()?,
            drift: sig.drift.mean_all()?,
            weighted_drift: weighted.mean_all()?,
            consistency: consistency.mean_all()?,
            semantic: semantic.mean_all()?,
            signals,
            stats,
            per_task,
            posterior: post,
        })
    }
}
