//! The actor–critic trained in imagination (sec:details): two-layer ELU MLPs, a tanh-squashed
//! Gaussian actor, spectral normalisation on both final layers, FiLM task conditioning in
//! multi-task runs, λ-returns, a slow (EMA) critic as regulariser, DreamerV3's percentile return
//! normalisation, Adam with global-norm gradient clipping.
//!
//! The actor is trained by back-propagating the λ-returns through the imagined rollout
//! (dynamics backprop, as Dreamer does for continuous actions); only the actor's variables are
//! stepped by its optimiser. The critic regresses the detached λ-returns, regularised towards
//! the slow critic.

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor, Var, D};
use candle_nn::VarMap;
use girl_nn::{clip_grad_norm, restore_tensor, Adam, AdamParams};
use girl_traits::{ensure_finite, Error as TraitsError, Metrics, Noise};
use serde::{Deserialize, Serialize};

use crate::returns::{lambda_returns, ReturnNorm};
use crate::Result;

mod nets;

use nets::Mlp;

/// How the actor's gradient reaches it from the imagined returns.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActorGrad {
    /// Back-propagates the normalised λ-returns through the imagined rollout to the actions
    /// (dynamics backprop, Dreamer's and DreamerV2's for continuous actions; the paper's).
    #[default]
    Dynamics,
    /// The score-function (REINFORCE) estimator of DreamerV3's actor loss,
    /// `−sg((R_λ − v)/S) · ln π(sg a | sg s) − α·H`: the advantage of each imagined action
    /// over the critic's value, normalised by the return scale, weights its log-probability on
    /// the detached states; the entropy estimate stays reparameterised. No gradient flows
    /// through the world model, so a sparse reward whose head is flat away from the goal still
    /// credits the actions of the trajectories that reach it.
    Reinforce,
}

/// Settings of the actor–critic.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActorCriticConfig {
    /// Hidden width of both MLPs (the paper gives no width: 512 at paper size).
    pub hidden: usize,
    /// Tasks for FiLM conditioning (0 or 1: single-task, no FiLM).
    pub tasks: usize,
    /// Actor learning rate (8·10⁻⁵).
    pub actor_lr: f64,
    /// Critic learning rate (8·10⁻⁵).
    pub critic_lr: f64,
    /// Global gradient-norm clip (100).
    pub grad_clip: f64,
    /// Discount γ (0.995).
    pub gamma: f64,
    /// λ of the λ-returns (0.95).
    pub lambda: f64,
    /// The actor's gradient estimator (dynamics backprop).
    pub actor_grad: ActorGrad,
    /// Entropy bonus weight η (3·10⁻⁴, DreamerV3's); with an [`entropy_target`] the
    /// temperature's starting value.
    ///
    /// [`entropy_target`]: ActorCriticConfig::entropy_target
    pub entropy: f64,
    /// Target entropy in nats per action dimension (`None`: the bonus stays at `entropy`). With a
    /// target the bonus's weight α is a temperature updated after every actor step by dual
    /// descent, `ln α ← ln α − entropy_lr · (H̄ / |A| − target)` (H̄ the imagined rollout's mean
    /// entropy estimate), clipped to [`entropy_min`, `entropy_max`], as SAC tunes its
    /// temperature: α falls while the actor is more random than the target and rises when it
    /// saturates. The tanh-squashed actor's entropy is at most about 0.67 nats per dimension
    /// (σ = `max_std` = 1); SAC's target is −1.
    ///
    /// [`entropy_min`]: ActorCriticConfig::entropy_min
    /// [`entropy_max`]: ActorCriticConfig::entropy_max
    pub entropy_target: Option<f64>,
    /// Step of the temperature's dual update, in `ln α` per nat of the gap per update (10⁻²).
    pub entropy_lr: f64,
    /// Smallest temperature (10⁻⁶).
    pub entropy_min: f64,
    /// Largest temperature (1).
    pub entropy_max: f64,
    /// Smallest action std before the tanh (0.1).
    pub min_std: f64,
    /// Largest action std before the tanh (1.0).
    pub max_std: f64,
    /// EMA fraction of the slow critic per update (0.02).
    pub slow_critic_fraction: f64,
    /// Weight of the slow-critic regulariser (1.0).
    pub slow_critic_reg: f64,
    /// EMA decay of the return percentiles (0.99).
    pub return_norm_decay: f64,
}

impl Default for ActorCriticConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl ActorCriticConfig {
    /// Paper sizes (sec:details, tab:hyperparams).
    pub fn paper() -> Self {
        Self {
            hidden: 512,
            tasks: 0,
            actor_lr: 8e-5,
            critic_lr: 8e-5,
            grad_clip: 100.0,
            gamma: 0.995,
            lambda: 0.95,
            actor_grad: ActorGrad::Dynamics,
            entropy: 3e-4,
            entropy_target: None,
            entropy_lr: 1e-2,
            entropy_min: 1e-6,
            entropy_max: 1.0,
            min_std: 0.1,
            max_std: 1.0,
            slow_critic_fraction: 0.02,
            slow_critic_reg: 1.0,
            return_norm_decay: 0.99,
        }
    }

    /// A CPU-sized preset: 128 hidden units, faster learning rates, and an entropy bonus of
    /// 10⁻² (with 3·10⁻⁴ the tanh-squashed actor saturates within a few hundred updates on
    /// the native tasks and stops exploring; measured in `docs/benchmarks.md`).
    pub fn small() -> Self {
        Self {
            hidden: 128,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            entropy: 1e-2,
            ..Self::paper()
        }
    }

    /// Rejects nonsense before a run starts.
    pub fn validate(&self) -> Result<()> {
        if self.hidden == 0 {
            return Err(TraitsError::invalid("actor_critic.hidden", "must be positive").into());
        }
        for (n, v) in [
            ("actor_lr", self.actor_lr),
            ("critic_lr", self.critic_lr),
            ("grad_clip", self.grad_clip),
            ("min_std", self.min_std),
        ] {
            if ensure_finite(n, v)? <= 0.0 {
                return Err(TraitsError::invalid(
                    format!("actor_critic.{n}"),
                    format!("{v} must be positive"),
                )
                .into());
            }
        }
        for (n, v) in [
            ("gamma", self.gamma),
            ("lambda", self.lambda),
            ("slow_critic_fraction", self.slow_critic_fraction),
            ("return_norm_decay", self.return_norm_decay),
        ] {
            if !(0.0..=1.0).contains(&ensure_finite(n, v)?) {
                return Err(TraitsError::invalid(
                    format!("actor_critic.{n}"),
                    format!("{v} is outside [0, 1]"),
                )
                .into());
            }
        }
        if self.max_std < self.min_std || !self.max_std.is_finite() {
            return Err(TraitsError::invalid(
                "actor_critic.max_std",
                "must be finite and ≥ min_std",
            )
            .into());
        }
        ensure_finite("actor_critic.entropy", self.entropy)?;
        if let Some(target) = self.entropy_target {
            ensure_finite("actor_critic.entropy_target", target)?;
            if ensure_finite("actor_critic.entropy_lr", self.entropy_lr)? < 0.0 {
                return Err(TraitsError::invalid("actor_critic.entropy_lr", "must be ≥ 0").into());
            }
            let (lo, hi) = (self.entropy_min, self.entropy_max);
            if !(lo > 0.0 && lo <= self.entropy && self.entropy <= hi && hi.is_finite()) {
                return Err(TraitsError::invalid(
                    "actor_critic.entropy_min/entropy/entropy_max",
                    format!(
                        "a tuned temperature needs 0 < entropy_min ≤ entropy ≤ entropy_max < ∞, got {lo} ≤ {} ≤ {hi}",
                        self.entropy
                    ),
                )
                .into());
            }
        }
        ensure_finite("actor_critic.slow_critic_reg", self.slow_critic_reg)?;
        Ok(())
    }
}

/// An imagined trajectory as the actor–critic reads it.
pub struct Trajectory {
    /// Model states `s_0 … s_H` as features `[H+1, N, F]` (in the graph, for dynamics backprop).
    pub feats: Tensor,
    /// Rewards on arrival in `s_1 … s_H` `[H, N]` (intrinsic bonus already added).
    pub rewards: Tensor,
    /// Continue probabilities on arrival `[H, N]`.
    pub continues: Tensor,
    /// Entropy estimates of the actions taken in `s_0 … s_{H−1}` `[H, N]`.
    pub entropies: Tensor,
    /// The standard-normal draws `ε` `[H, N, A]` behind those actions (`a = tanh(μ + σ·ε)`,
    /// [`ActorCritic::act_sample`]); needed by [`ActorGrad::Reinforce`], which rebuilds each
    /// action's log-probability on the detached states.
    pub eps: Option<Tensor>,
    /// Task one-hots `[N, tasks]` in multi-task runs.
    pub tasks: Option<Tensor>,
}

/// Actor, critic, slow critic, their optimisers and the return normaliser.
pub struct ActorCritic {
    cfg: ActorCriticConfig,
    feat_dim: usize,
    action_dim: usize,
    varmap: VarMap,
    actor: Mlp,
    critic: Mlp,
    slow: Mlp,
    actor_opt: Adam,
    critic_opt: Adam,
    norm: ReturnNorm,
    /// The entropy bonus's weight α: `cfg.entropy`, or the tuned temperature with a target.
    temperature: f64,
}

fn named_vars(varmap: &VarMap, prefix: &str) -> Result<Vec<(String, Var)>> {
    let data = varmap
        .data()
        .lock()
        .map_err(|_| TraitsError::invalid("varmap", "poisoned lock"))?;
    let mut v: Vec<(String, Var)> = data
        .iter()
        .filter(|(k, _)| k.starts_with(prefix) && !k.ends_with("sn_u"))
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(v)
}

impl ActorCritic {
    /// A fresh actor–critic over features of size `feat_dim` and actions of size `action_dim`,
    /// every weight drawn from [`Noise`] seeded by `seed`.
    pub fn new(
        cfg: ActorCriticConfig,
        feat_dim: usize,
        action_dim: usize,
        seed: u64,
    ) -> Result<Self> {
        Self::new_on(cfg, feat_dim, action_dim, seed, &Device::Cpu)
    }

    /// [`ActorCritic::new`] with its variables on `device` (the same seeded values on every
    /// device: they are drawn on the CPU's generator).
    pub fn new_on(
        cfg: ActorCriticConfig,
        feat_dim: usize,
        action_dim: usize,
        seed: u64,
        device: &Device,
    ) -> Result<Self> {
        cfg.validate()?;
        if feat_dim == 0 || action_dim == 0 {
            return Err(TraitsError::invalid(
                "actor_critic dims",
                "features and actions must be non-empty",
            )
            .into());
        }
        let varmap = VarMap::new();
        let h = cfg.hidden;
        let dev = device;
        let actor = Mlp::new(
            &varmap,
            dev,
            "actor",
            feat_dim,
            h,
            2 * action_dim,
            cfg.tasks,
        )?;
        let critic = Mlp::new(&varmap, dev, "critic", feat_dim, h, 1, cfg.tasks)?;
        let slow = Mlp::new(&varmap, dev, "slow", feat_dim, h, 1, cfg.tasks)?;
        reseed(&varmap, seed)?;
        copy_prefix(&varmap, "critic", "slow", 1.0)?;
        let actor_opt = Adam::new(
            named_vars(&varmap, "actor")?,
            AdamParams::with_lr(cfg.actor_lr),
        )?;
        let critic_opt = Adam::new(
            named_vars(&varmap, "critic")?,
            AdamParams::with_lr(cfg.critic_lr),
        )?;
        let norm = ReturnNorm::new(cfg.return_norm_decay);
        let temperature = cfg.entropy;
        Ok(Self {
            cfg,
            feat_dim,
            action_dim,
            varmap,
            actor,
            critic,
            slow,
            actor_opt,
            critic_opt,
            norm,
            temperature,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ActorCriticConfig {
        &self.cfg
    }

    fn check_feats(&self, feats: &Tensor) -> Result<()> {
        if feats.dim(D::Minus1)? != self.feat_dim {
            return Err(TraitsError::shape(
                "actor-critic features",
                format!("[..., {}]", self.feat_dim),
                feats.dims(),
            )
            .into());
        }
        Ok(())
    }

    /// A copy of the actor head's power-iteration vector, which training moves (the spectral
    /// norm takes one power-iteration step per [`ActorCritic::act_sample`]; acting with
    /// [`ActorCritic::act`] leaves it as it is, sampled or not).
    pub fn actor_power_vector(&self) -> Result<Tensor> {
        self.actor.head_power_vector()
    }

    /// Actions for features `[N, F]`: a tanh-squashed Gaussian sample (training, exploration) or
    /// its mode `tanh(μ)` (evaluation), with the sample's entropy estimate `−ln π(a)` `[N]`.
    pub fn act(
        &self,
        feats: &Tensor,
        task: Option<&Tensor>,
        noise: &mut Noise,
        sample: bool,
    ) -> Result<(Tensor, Tensor)> {
        self.check_feats(feats)?;
        // acting is inference: the spectral norm's power iteration steps only in training
        let (mean, std) = self.policy(feats, task, false)?;
        if sample {
            let (a, ent, _) = Self::sample(&mean, &std, noise)?;
            return Ok((a, ent));
        }
        let n = feats.dims()[..feats.rank() - 1].to_vec();
        Ok((mean.tanh()?, Tensor::zeros(n, DType::F32, feats.device())?))
    }

    /// A tanh-squashed Gaussian sample for features `[N, F]`: the action, its entropy estimate
    /// `−ln π(a)` `[N]` (reparameterised: in the graph through `μ` and `σ`) and the draw `ε`
    /// `[N, A]` it came from.
    pub fn act_sample(
        &self,
        feats: &Tensor,
        task: Option<&Tensor>,
        noise: &mut Noise,
    ) -> Result<(Tensor, Tensor, Tensor)> {
        self.check_feats(feats)?;
        let (mean, std) = self.policy(feats, task, true)?;
        Self::sample(&mean, &std, noise)
    }

    /// `tanh(μ + σ·ε)`, its entropy estimate `−ln π(a)` and the draw `ε`.
    fn sample(mean: &Tensor, std: &Tensor, noise: &mut Noise) -> Result<(Tensor, Tensor, Tensor)> {
        let eps = noise.randn(mean.shape(), DType::F32, mean.device())?;
        let u = (mean + (std * &eps)?)?;
        let action = u.tanh()?;
        let log_pi = tanh_gaussian_log_prob(&eps.sqr()?, std, &action)?;
        Ok((action, log_pi.neg()?, eps))
    }

    /// The actor's Gaussian `(μ, σ)` before the tanh, `[..., A]` each.
    fn policy(
        &self,
        feats: &Tensor,
        task: Option<&Tensor>,
        train: bool,
    ) -> Result<(Tensor, Tensor)> {
        let out = self.actor.forward(feats, task, train)?;
        let a = self.action_dim;
        let mean = out.narrow(D::Minus1, 0, a)?;
        let raw = out.narrow(D::Minus1, a, a)?;
        let std = ((candle_nn::ops::sigmoid(&(raw + 2.0)?)?
            * (self.cfg.max_std - self.cfg.min_std))?
            + self.cfg.min_std)?;
        Ok((mean, std))
    }

    /// DreamerV3's actor objective on the detached states `s_0 … s_{H−1}` `[H, N, F]`:
    /// `sg(adv) · ln π(sg a) + α·H`, `[H, N]`, with `a = tanh(μ + σ·ε)` rebuilt from the
    /// trajectory's draws (the same action imagination took, up to the power iteration's step).
    fn reinforce_objective(
        &self,
        states: &Tensor,
        tasks: Option<&Tensor>,
        eps: &Tensor,
        advantage: &Tensor,
    ) -> Result<Tensor> {
        let (mean, std) = self.policy(states, tasks, false)?;
        let u = (&mean + (&std * eps)?)?;
        let action = u.tanh()?;
        // the score function: ln π at the detached pre-tanh sample, gradients through μ and σ
        let z = ((u.detach() - &mean)? / &std)?;
        let log_pi = tanh_gaussian_log_prob(&z.sqr()?, &std, &action.detach())?;
        // the entropy estimate, reparameterised as in `act_sample`
        let entropy = tanh_gaussian_log_prob(&eps.sqr()?, &std, &action)?.neg()?;
        Ok(((advantage.detach() * log_pi)? + (entropy * self.temperature)?)?)
    }

    /// One actor and one critic update on an imagined trajectory; returns the metrics.
    pub fn update(&mut self, traj: &Trajectory) -> Result<Metrics> {
        let feats = &traj.feats;
        self.check_feats(feats)?;
        let h = traj.rewards.dim(0)?;
        let task_h = |t: &Option<Tensor>| -> Result<Option<Tensor>> {
            Ok(match t {
                Some(t) => Some(
                    t.unsqueeze(0)?
                        .broadcast_as((h + 1, t.dim(0)?, t.dim(1)?))?
                        .contiguous()?,
                ),
                None => None,
            })
        };
        let tasks = task_h(&traj.tasks)?;
        let values = self
            .critic
            .forward(feats, tasks.as_ref(), false)?
            .squeeze(D::Minus1)?; // [H+1, N]
        let returns = lambda_returns(
            &traj.rewards,
            &traj.continues,
            &values,
            self.cfg.gamma,
            self.cfg.lambda,
        )?;
        // discount weights w_0 = 1, w_t = Π_{k<t} γ c_k
        let disc = (traj.continues.detach() * self.cfg.gamma)?;
        let ones = Tensor::ones((1, disc.dim(1)?), disc.dtype(), disc.device())?;
        let weights = Tensor::cat(&[&ones, &disc.narrow(0, 0, h - 1)?], 0)?;
        let weights = cumprod0(&weights)?;
        let scale = self.norm.update(&returns)?;

        let objective = match self.cfg.actor_grad {
            // maximise normalised returns (+ entropy), gradients through the imagined rollout;
            // the entropy estimates stay in the graph: the bonus must reach the actor
            ActorGrad::Dynamics => ((&returns / scale)? + (&traj.entropies * self.temperature)?)?,
            ActorGrad::Reinforce => {
                let eps = traj.eps.as_ref().ok_or_else(|| {
                    TraitsError::invalid(
                        "trajectory",
                        "actor_grad = reinforce needs the actions' draws (Trajectory::eps)",
                    )
                })?;
                let states = feats.detach().narrow(0, 0, h)?;
                let task_h = tasks.as_ref().map(|t| t.narrow(0, 0, h)).transpose()?;
                let advantage = ((&returns - values.narrow(0, 0, h)?)? / scale)?;
                self.reinforce_objective(&states, task_h.as_ref(), eps, &advantage)?
            }
        };
        let actor_loss = (objective * &weights)?.mean_all()?.neg()?;
        let mut actor_grads = actor_loss.backward()?;
        let actor_vars = self.actor_opt.vars();
        let actor_norm = clip_grad_norm(&mut actor_grads, &actor_vars, self.cfg.grad_clip)?;

        // critic: regress detached returns, regularised towards the slow critic
        let f = feats.detach().narrow(0, 0, h)?;
        let task_h = tasks.as_ref().map(|t| t.narrow(0, 0, h)).transpose()?;
        let v = self
            .critic
            .forward(&f, task_h.as_ref(), true)?
            .squeeze(D::Minus1)?;
        let slow = self
            .slow
            .forward(&f, task_h.as_ref(), false)?
            .squeeze(D::Minus1)?
            .detach();
        let target = returns.detach();
        let td = ((&v - &target)?.sqr()? * 0.5)?;
        let reg = ((&v - &slow)?.sqr()? * (0.5 * self.cfg.slow_critic_reg))?;
        let critic_loss = ((td + reg)? * &weights)?.mean_all()?;
        let mut critic_grads = critic_loss.backward()?;
        let critic_vars = self.critic_opt.vars();
        let critic_norm = clip_grad_norm(&mut critic_grads, &critic_vars, self.cfg.grad_clip)?;
        // both losses and both gradients are checked before either network is stepped: a
        // failed update leaves the actor, the critic and their optimisers as they were (the
        // critic's loss reads nothing the actor's step changes)
        let scalar = |t: &Tensor| -> Result<f64> {
            Ok(t.to_dtype(DType::F64)?.mean_all()?.to_scalar::<f64>()?)
        };
        ensure_finite("actor_loss", scalar(&actor_loss)?)?;
        ensure_finite("actor_grad_norm", actor_norm)?;
        ensure_finite("critic_loss", scalar(&critic_loss)?)?;
        ensure_finite("critic_grad_norm", critic_norm)?;
        self.actor_opt.step(&actor_grads)?;
        self.critic_opt.step(&critic_grads)?;
        copy_prefix(
            &self.varmap,
            "critic",
            "slow",
            self.cfg.slow_critic_fraction,
        )?;

        let entropy = scalar(&traj.entropies)?;
        if let Some(target) = self.cfg.entropy_target {
            let gap = entropy / self.action_dim as f64 - target;
            let ln = self.temperature.ln() - self.cfg.entropy_lr * gap;
            self.temperature = ln.exp().clamp(self.cfg.entropy_min, self.cfg.entropy_max);
        }

        let mut m = Metrics::new();
        m.insert("actor_loss".into(), scalar(&actor_loss)?);
        m.insert("critic_loss".into(), scalar(&critic_loss)?);
        m.insert("actor_grad_norm".into(), actor_norm);
        m.insert("critic_grad_norm".into(), critic_norm);
        m.insert("imag_return".into(), scalar(&returns)?);
        m.insert("imag_value".into(), scalar(&values)?);
        m.insert("imag_entropy".into(), entropy);
        m.insert("entropy_temperature".into(), self.temperature);
        m.insert("return_scale".into(), scale);
        for (k, v) in &m {
            ensure_finite(k, *v)?;
        }
        Ok(m)
    }

    /// The critic's values `[N]` for features `[N, F]`.
    pub fn value(&self, feats: &Tensor, task: Option<&Tensor>) -> Result<Tensor> {
        self.check_feats(feats)?;
        Ok(self
            .critic
            .forward(feats, task, false)?
            .squeeze(D::Minus1)?)
    }

    /// Every tensor of the actor–critic's state (weights, spectral-norm vectors, optimiser
    /// moments), keyed for a checkpoint.
    pub fn state(&self) -> Result<Vec<(String, Tensor)>> {
        let data = self
            .varmap
            .data()
            .lock()
            .map_err(|_| TraitsError::invalid("varmap", "poisoned lock"))?;
        let mut out: Vec<(String, Tensor)> = data
            .iter()
            .map(|(k, v)| (format!("ac.{k}"), v.as_tensor().clone()))
            .collect();
        drop(data);
        out.sort_by(|a, b| a.0.cmp(&b.0));
        out.extend(self.actor_opt.state("opt.actor.")?);
        out.extend(self.critic_opt.state("opt.critic.")?);
        Ok(out)
    }

    /// Restores a [`ActorCritic::state`].
    pub fn load_state(&mut self, tensors: &HashMap<String, Tensor>) -> Result<()> {
        {
            let data = self
                .varmap
                .data()
                .lock()
                .map_err(|_| TraitsError::invalid("varmap", "poisoned lock"))?;
            for (k, v) in data.iter() {
                v.set(&restore_tensor(tensors, &format!("ac.{k}"), v)?)?;
            }
        }
        self.actor_opt.load_state("opt.actor.", tensors)?;
        self.critic_opt.load_state("opt.critic.", tensors)?;
        Ok(())
    }

    /// The return normaliser (its state goes into checkpoints as JSON).
    pub fn return_norm(&self) -> &ReturnNorm {
        &self.norm
    }

    /// Replaces the return normaliser (when resuming).
    pub fn set_return_norm(&mut self, norm: ReturnNorm) {
        self.norm = norm;
    }

    /// The entropy bonus's weight α in the next update: `entropy`, or the tuned temperature
    /// when the config sets an `entropy_target` (it goes into checkpoints then).
    pub fn temperature(&self) -> f64 {
        self.temperature
    }

    /// Sets the tuned temperature (when resuming); without an `entropy_target` the weight stays
    /// `entropy` and this is refused. The value must be inside [`entropy_min`, `entropy_max`].
    ///
    /// [`entropy_min`]: ActorCriticConfig::entropy_min
    /// [`entropy_max`]: ActorCriticConfig::entropy_max
    pub fn set_temperature(&mut self, t: f64) -> Result<()> {
        if self.cfg.entropy_target.is_none() {
            return Err(TraitsError::invalid(
                "entropy_temperature",
                "set without actor_critic.entropy_target",
            )
            .into());
        }
        if !(self.cfg.entropy_min..=self.cfg.entropy_max)
            .contains(&ensure_finite("entropy_temperature", t)?)
        {
            return Err(TraitsError::invalid(
                "entropy_temperature",
                format!(
                    "{t} is outside [{}, {}]",
                    self.cfg.entropy_min, self.cfg.entropy_max
                ),
            )
            .into());
        }
        self.temperature = t;
        Ok(())
    }
}

/// `ln π(a)` of a tanh-squashed Gaussian summed over the last dim, from the squared standardised
/// pre-tanh sample `z²`, the std and the action: `ln N(u; μ, σ) − Σ ln(1 − tanh²u)`.
fn tanh_gaussian_log_prob(z2: &Tensor, std: &Tensor, action: &Tensor) -> Result<Tensor> {
    let log_n = ((z2 * -0.5)? - std.log()?)? - 0.5 * (2.0 * std::f64::consts::PI).ln();
    let log_jac = ((action.sqr()?.neg()? + 1.0)? + 1e-6)?.log()?;
    Ok((log_n? - log_jac)?.sum(D::Minus1)?)
}

/// Cumulative product along dim 0.
fn cumprod0(x: &Tensor) -> Result<Tensor> {
    let mut rows = Vec::with_capacity(x.dim(0)?);
    let mut acc = x.get(0)?;
    rows.push(acc.clone());
    for t in 1..x.dim(0)? {
        acc = (acc * x.get(t)?)?;
        rows.push(acc.clone());
    }
    Ok(Tensor::stack(&rows, 0)?)
}

/// Draws every variable from seeded noise: weights uniform in ±1/√fan_in (PyTorch's Linear
/// default), biases zero, FiLM zero, spectral-norm vectors N(0, 1).
fn reseed(varmap: &VarMap, seed: u64) -> Result<()> {
    let mut noise = Noise::new(seed);
    let data = varmap
        .data()
        .lock()
        .map_err(|_| TraitsError::invalid("varmap", "poisoned lock"))?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let v = &data[name];
        let t = if name.ends_with("sn_u") {
            noise.randn(v.shape(), v.dtype(), v.device())?
        } else if name.contains("film") || name.ends_with("bias") {
            v.as_tensor().zeros_like()?
        } else if let &[inp, out] = v.dims() {
            // weights are stored [in, out]: drawn in PyTorch's [out, in] order and transposed,
            // so that a seed gives the values it gave the [out, in] layout
            let bound = 1.0 / (inp as f64).sqrt();
            let w = ((noise.rand((out, inp), v.dtype(), v.device())? * (2.0 * bound))? - bound)?;
            w.t()?.contiguous()?
        } else {
            return Err(TraitsError::invalid(
                "actor_critic init",
                format!("{name} has shape {:?}", v.dims()),
            )
            .into());
        };
        v.set(&t)?;
    }
    Ok(())
}

/// `dst ← (1 − f)·dst + f·src` for every variable `src.*` with a twin `dst.*`.
fn copy_prefix(varmap: &VarMap, src: &str, dst: &str, f: f64) -> Result<()> {
    let data = varmap
        .data()
        .lock()
        .map_err(|_| TraitsError::invalid("varmap", "poisoned lock"))?;
    for (k, v) in data.iter() {
        if let Some(rest) = k.strip_prefix(&format!("{src}.")) {
            if rest.ends_with("sn_u") {
                continue;
            }
            if let Some(d) = data.get(&format!("{dst}.{rest}")) {
                let mixed = ((d.as_tensor() * (1.0 - f))? + (v.as_tensor() * f)?)?;
                d.set(&mixed)?;
            }
        }
    }
    Ok(())
}
