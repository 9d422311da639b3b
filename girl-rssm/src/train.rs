//! One world-model train step: forward (eq:full), backward, global-norm clipping, Adam.

use candle_core::Var;
use girl_nn::{Adam, AdamParams};
use girl_traits::{DriftStats, Noise, TrustRegion};

use crate::error::Result;
use crate::loss::LossMetrics;
use crate::model::{Rssm, SequenceBatch};
use crate::{ParamGroup, TrainConfig};

/// What one train step reports.
#[derive(Clone, Debug)]
pub struct StepOutput {
    /// The loss terms.
    pub metrics: LossMetrics,
    /// The batch's Δ, EIG, RPL for the trust region's `update`.
    pub stats: DriftStats,
    /// Per-task statistics when the batch has tasks.
    pub per_task: Option<Vec<Option<DriftStats>>>,
    /// The global gradient norm before clipping.
    pub grad_norm: f64,
}

/// Adam ([`girl_nn::Adam`], no weight decay) over the model's non-frozen variables.
pub struct ModelTrainer {
    cfg: TrainConfig,
    opt: Adam,
    vars: Vec<Var>,
}

impl std::fmt::Debug for ModelTrainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModelTrainer")
            .field("cfg", &self.cfg)
            .field("vars", &self.vars.len())
            .finish()
    }
}

impl ModelTrainer {
    /// An optimiser for every variable of `model` outside `cfg.frozen`.
    pub fn new(model: &Rssm, cfg: TrainConfig) -> Result<Self> {
        cfg.validate()?;
        let named: Vec<(String, Var)> = model
            .vars()
            .iter()
            .filter(|(name, _)| !cfg.frozen.iter().any(|g: &ParamGroup| g.contains(name)))
            .map(|(name, v)| (name.clone(), v.clone()))
            .collect();
        let vars = named.iter().map(|(_, v)| v.clone()).collect();
        let params = AdamParams {
            lr: cfg.lr,
            beta1: cfg.beta1,
            beta2: cfg.beta2,
            eps: cfg.eps,
            weight_decay: 0.0,
        };
        let opt = Adam::new(named, params)?;
        Ok(Self { cfg, opt, vars })
    }

    /// The variables this trainer updates.
    pub fn trainable(&self) -> &[Var] {
        &self.vars
    }

    /// One step on `batch` with β from `trust` (which the caller then updates with the returned
    /// statistics). A non-finite loss or gradient is an error and leaves the weights unchanged.
    pub fn step(
        &mut self,
        model: &Rssm,
        batch: &SequenceBatch,
        trust: &dyn TrustRegion,
        env_step: u64,
        noise: &mut Noise,
    ) -> Result<StepOutput> {
        let loss = model.loss(batch, trust, env_step, noise)?;
        let metrics = loss.metrics(model.config().loss.consistency)?;
        girl_traits::ensure_finite("world-model loss", metrics.total)?;
        let mut grads = loss.total.backward()?;
        let grad_norm = girl_nn::clip_grad_norm(
            &mut grads,
            &self.vars,
            self.cfg.grad_clip.unwrap_or(f64::INFINITY),
        )?;
        self.opt.step(&grads)?;
        Ok(StepOutput {
            metrics,
            stats: loss.stats,
            per_task: loss.per_task,
            grad_norm,
        })
    }
}
