//! Rolling the prior: imagination under a policy, the open-loop roll on real actions, and the
//! Drift-Fidelity Metric DFM(L) (eq:dfm).

use candle_core::{DType, Tensor};
use girl_traits::{DiagGaussian, Noise};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::{invalid, shape, Result};
use crate::model::{LatentState, Posterior, Rssm, SequenceBatch};
use crate::prior::EnsemblePrior;
use crate::MemberChoice;

/// An imagined rollout of N trajectories for H steps.
#[derive(Clone, Debug)]
pub struct Imagined {
    /// `h_0..h_H`, `[H+1, N, deter]` (index 0 is the start state).
    pub h: Tensor,
    /// `z_0..z_H`, `[H+1, N, stoch]`.
    pub z: Tensor,
    /// `a_0..a_{H−1}` from the policy, `[H, N, A]`; `a_τ` leads to state τ+1.
    pub actions: Tensor,
    /// `ĉ_τ = Ψ(h_τ)` for τ = 1..H, `[H, N, d_g]`.
    pub c_hat: Tensor,
    /// The K prior members at τ = 1..H, `[K, H, N, stoch]` (EIG as an intrinsic reward reads
    /// them); they carry no gradient.
    pub members: DiagGaussian,
}

impl Imagined {
    /// The features `[h, z]` of every state, `[H+1, N, deter + stoch]`.
    pub fn feat(&self) -> Result<Tensor> {
        Ok(Tensor::cat(&[&self.h, &self.z], 2)?)
    }
}

/// The open-loop roll: a posterior over the whole batch, and the prior rolled from the end of the
/// prefix on the real actions.
#[derive(Clone, Debug)]
pub struct OpenLoop {
    /// The filtering posterior over all T steps.
    pub posterior: Posterior,
    /// The prefix length P (the roll starts from the posterior state at P−1).
    pub prefix: usize,
    /// The open-loop `h` at steps P..P+L, `[B, L, deter]`.
    pub h: Tensor,
    /// The sampled open-loop `z`, `[B, L, stoch]`.
    pub z: Tensor,
    /// The prior members at steps P..P+L, `[K, B, L, stoch]`.
    pub members: DiagGaussian,
}

/// What conditions the prior in an open-loop roll.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RollGrounding {
    /// The batch's real grounding `c_t` (eq:dfm).
    #[default]
    Real,
    /// The semantic head's `ĉ_t = Ψ(h_t)`, as imagination conditions it: the roll then sees
    /// nothing of the real episode after the prefix but its actions.
    Semantic,
}

impl OpenLoop {
    /// The features `[h, z]` of the open-loop steps, `[B, L, deter + stoch]`.
    pub fn feat(&self) -> Result<Tensor> {
        Ok(Tensor::cat(&[&self.h, &self.z], 2)?)
    }
}

/// DFM(L) of a batch: the mean over ℓ = 1..L of the per-step drift.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Dfm {
    /// `E_b[(1/K) Σ_k KL(q(z_{P−1+ℓ}) ‖ p_k^{(ℓ)})]` for ℓ = 1..L.
    pub per_step: Vec<f64>,
    /// `DFM(L) = (1/L) Σ_ℓ per_step[ℓ]`.
    pub dfm: f64,
}

impl Rssm {
    /// Draws `z` from the K members `[K, N, d]` by the configured [`MemberChoice`].
    pub fn sample_members(&self, members: &DiagGaussian, noise: &mut Noise) -> Result<Tensor> {
        let (k, n, d) = members.mean().dims3()?;
        let eps = noise.randn((n, d), DType::F32, &self.device)?;
        let (mean, std) = match self.cfg.imagine_member {
            MemberChoice::Mixture => {
                let mut mask = vec![0f32; k * n];
                for i in 0..n {
                    mask[noise.rng().random_range(0..k) * n + i] = 1.0;
                }
                let m = Tensor::from_vec(mask, (k, n, 1), &self.device)?;
                (
                    members.mean().broadcast_mul(&m)?.sum(0)?,
                    members.std().broadcast_mul(&m)?.sum(0)?,
                )
            }
            MemberChoice::Member { k: j } => (members.mean().get(j)?, members.std().get(j)?),
            MemberChoice::MomentMatched => {
                let mean = members.mean().mean(0)?;
                let second = (members.std().sqr()? + members.mean().sqr()?)?.mean(0)?;
                let var = (second - mean.sqr()?)?.relu()?;
                (mean, var.sqrt()?)
            }
        };
        Ok((mean + (std * eps)?)?)
    }

    /// One imagined latent at `h` and `c'`, drawn as [`Rssm::sample_members`] draws it (the same
    /// noise), and the K members there without a graph. With a drawn or fixed member only that
    /// member's head is in the latent's graph ([`EnsemblePrior::chosen`]), so the actor's
    /// backward pass through imagination runs one head per trajectory instead of K; the
    /// moment-matched Gaussian needs all K in the graph.
    fn imagine_draw(
        &self,
        prior: &EnsemblePrior,
        h: &Tensor,
        cond: &Tensor,
        noise: &mut Noise,
    ) -> Result<(Tensor, DiagGaussian)> {
        let choice = self.cfg.imagine_member;
        if self.cfg.ensemble == 1 || choice == MemberChoice::MomentMatched {
            // one member, or a Gaussian of all K: the members' graph is the latent's
            let members = prior.members_at(h, cond)?;
            let z = self.sample_members(&members, noise)?;
            return Ok((z, members.detach()));
        }
        let members = prior.members_at(&h.detach(), &cond.detach())?;
        let (k, n, d) = members.mean().dims3()?;
        let eps = noise.randn((n, d), DType::F32, &self.device)?;
        let pick: Vec<usize> = match choice {
            MemberChoice::Member { k: j } => vec![j; n],
            _ => (0..n).map(|_| noise.rng().random_range(0..k)).collect(),
        };
        let (mean, std) = prior.chosen(h, cond, &pick)?;
        Ok(((mean + (std * eps)?)?, members))
    }

    /// Imagines `horizon` steps from `start` under `policy` (features `[N, deter + stoch]` →
    /// actions `[N, A]`), with `ĉ = Ψ(h)` in place of the grounding and, with a task embedding,
    /// each trajectory's task `tasks[i]`. Gradients flow through the model's weights; call it on
    /// [`Rssm::detached`] to stop them.
    pub fn imagine<F>(
        &self,
        start: &LatentState,
        tasks: Option<&[usize]>,
        horizon: usize,
        mut policy: F,
        noise: &mut Noise,
    ) -> Result<Imagined>
    where
        F: FnMut(&Tensor) -> Result<Tensor>,
    {
        let cfg = &self.cfg;
        let n = start.h.dim(0)?;
        if start.h.dims() != [n, cfg.deter] || start.z.dims() != [n, cfg.stoch] {
            return Err(shape(
                "imagination start (h, z)",
                ([n, cfg.deter], [n, cfg.stoch]),
                (start.h.dims(), start.z.dims()),
            ));
        }
        if horizon == 0 {
            return Err(invalid("horizon", "must be at least 1"));
        }
        self.check_tasks(tasks, n)?;
        let prior = self.prior();
        let (mut hs, mut zs, mut acts, mut chats, mut means, mut stds) = (
            vec![start.h.clone()],
            vec![start.z.clone()],
            vec![],
            vec![],
            vec![],
            vec![],
        );
        let mut state = start.clone();
        for _ in 0..horizon {
            let a = policy(&state.feat()?)?;
            if a.dims() != [n, cfg.action_dim] {
                return Err(shape("policy action", [n, cfg.action_dim], a.dims()));
            }
            let h = self.gru_step(&state.h, &state.z, &a)?;
            let c_hat = self.semantic(&h)?;
            let (z, members) =
                self.imagine_draw(&prior, &h, &self.condition(&c_hat, tasks)?, noise)?;
            hs.push(h.clone());
            zs.push(z.clone());
            acts.push(a);
            chats.push(c_hat);
            means.push(members.mean().clone());
            stds.push(members.std().clone());
            state = LatentState { h, z };
        }
        Ok(Imagined {
            h: Tensor::stack(&hs, 0)?,
            z: Tensor::stack(&zs, 0)?,
            actions: Tensor::stack(&acts, 0)?,
            c_hat: Tensor::stack(&chats, 0)?,
            members: DiagGaussian::new(Tensor::stack(&means, 1)?, Tensor::stack(&stds, 1)?)?,
        })
    }

    /// Observes the whole batch, then rolls the prior from the posterior state at step
    /// `prefix − 1` for `horizon` steps on the batch's real actions and real grounding
    /// `c_{P..P+L}` (eq:dfm conditions on them). An episode start inside the roll resets the
    /// state, as in `observe`. Needs `1 ≤ prefix` and `prefix + horizon ≤ T`.
    pub fn open_loop(
        &self,
        batch: &SequenceBatch,
        prefix: usize,
        horizon: usize,
        noise: &mut Noise,
    ) -> Result<OpenLoop> {
        self.open_loop_with(batch, prefix, horizon, RollGrounding::Real, noise)
    }

    /// [`Rssm::open_loop`] with the prior conditioned as `grounding` says: on the real `c_t`
    /// (eq:dfm) or on `Ψ(h_t)` (as in imagination), to compare the two against the real episode.
    pub fn open_loop_with(
        &self,
        batch: &SequenceBatch,
        prefix: usize,
        horizon: usize,
        grounding: RollGrounding,
        noise: &mut Noise,
    ) -> Result<OpenLoop> {
        let (b, t) = self.check_batch(batch)?;
        if prefix == 0 || horizon == 0 || prefix + horizon > t {
            return Err(invalid(
                "open-loop window",
                format!("prefix {prefix} + horizon {horizon} must fit in T = {t}, both ≥ 1"),
            ));
        }
        let post = self.observe_embedded(
            &self.embed(&batch.obs)?,
            &batch.actions,
            &batch.is_first,
            (b, t),
            noise,
        )?;
        let prior = self.prior();
        let mut state = post.state_at(prefix - 1)?;
        let keep = batch.is_first.affine(-1.0, 1.0)?.unsqueeze(2)?;
        let (mut hs, mut zs, mut means, mut stds) = (vec![], vec![], vec![], vec![]);
        for i in prefix..prefix + horizon {
            let k = keep.narrow(1, i, 1)?.squeeze(1)?;
            let a = batch
                .actions
                .narrow(1, i, 1)?
                .squeeze(1)?
                .broadcast_mul(&k)?;
            let h = self.gru_step(&state.h.broadcast_mul(&k)?, &state.z.broadcast_mul(&k)?, &a)?;
            let c = match grounding {
                RollGrounding::Real => batch.grounding.narrow(1, i, 1)?.squeeze(1)?,
                RollGrounding::Semantic => self.semantic(&h)?,
            };
            let members = prior.members_at(&h, &self.condition(&c, batch.tasks.as_deref())?)?;
            let z = self.sample_members(&members, noise)?;
            hs.push(h.clone());
            zs.push(z.clone());
            means.push(members.mean().clone());
            stds.push(members.std().clone());
            state = LatentState { h, z };
        }
        Ok(OpenLoop {
            posterior: post,
            prefix,
            h: Tensor::stack(&hs, 1)?,
            z: Tensor::stack(&zs, 1)?,
            members: DiagGaussian::new(Tensor::stack(&means, 2)?, Tensor::stack(&stds, 2)?)?,
        })
    }

    /// DFM(L) (eq:dfm) on a batch: the open-loop roll of [`Rssm::open_loop`] on detached weights
    /// (no autodiff graph, so L = 1000 costs only the roll), and at each ℓ the drift of eq:drift
    /// with K members — the mean over members of `KL(q ‖ p_k)`, the same Δ the trust region reads.
    pub fn dfm(
        &self,
        batch: &SequenceBatch,
        prefix: usize,
        horizon: usize,
        noise: &mut Noise,
    ) -> Result<Dfm> {
        self.dfm_with(batch, prefix, horizon, RollGrounding::Real, noise)
    }

    /// [`Rssm::dfm`] on the roll of [`Rssm::open_loop_with`]: with [`RollGrounding::Semantic`]
    /// the drift of the rolls imagination makes (the prior on `Ψ(h)`), where eq:dfm's prior
    /// reads the real `c_t`.
    pub fn dfm_with(
        &self,
        batch: &SequenceBatch,
        prefix: usize,
        horizon: usize,
        grounding: RollGrounding,
        noise: &mut Noise,
    ) -> Result<Dfm> {
        let model = self.detached()?;
        let ol = model.open_loop_with(batch, prefix, horizon, grounding, noise)?;
        let q = ol.posterior.dist.narrow(1, prefix, horizon)?; // [B, L, d]
        let kl = girl_traits::drift(&q, &ol.members)?; // [B, L]
        let per_step: Vec<f64> = kl.mean(0)?.to_dtype(DType::F64)?.to_vec1::<f64>()?;
        let dfm = per_step.iter().sum::<f64>() / per_step.len() as f64;
        girl_traits::ensure_finite("DFM", dfm)?;
        Ok(Dfm { per_step, dfm })
    }
}
