//! Grounders: observations → the grounding vector `c_t ∈ R^{d_g}` (eq:ct).

use std::collections::HashMap;

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Tensor, Var};

use crate::{Error, Result};

/// A batch of observations as tensors, flattened over batch and time (`N = B·T`).
///
/// Fields a grounder does not read may be `None`.
#[derive(Clone, Debug, Default)]
pub struct ObsBatch {
    /// Frames `[N, C, H, W]`, `f32` in `[0, 1]`.
    pub pixels: Option<Tensor>,
    /// State vectors `[N, d_s]`.
    pub state: Option<Tensor>,
    /// Windows of past states `[N, W, d_s]`, oldest first, ending at the current step.
    pub window: Option<Tensor>,
    /// Which window entries are real `[N, W]` (1) rather than padding before an episode start (0).
    pub window_mask: Option<Tensor>,
    /// Cached features of the grounder's frozen part `[N, d_f]` ([`FeatureCache::features`],
    /// stored by a replay once per observation): a grounder that offers them reads these in
    /// place of the observations they were computed from.
    pub features: Option<Tensor>,
}

impl ObsBatch {
    /// The batch size `N`, from the first field present.
    pub fn len(&self) -> Result<usize> {
        match self.fields().next() {
            Some(t) => Ok(t.dim(0)?),
            None => Err(Error::invalid("ObsBatch", "holds no observations")),
        }
    }

    /// Whether the batch holds no observations at all.
    pub fn is_empty(&self) -> bool {
        self.len().map(|n| n == 0).unwrap_or(true)
    }

    /// The device of the first field present (CPU when empty).
    pub fn device(&self) -> Device {
        self.fields()
            .next()
            .map(|t| t.device().clone())
            .unwrap_or(Device::Cpu)
    }

    fn fields(&self) -> impl Iterator<Item = &Tensor> {
        [&self.pixels, &self.state, &self.window, &self.features]
            .into_iter()
            .flatten()
    }
}

/// What a grounder reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GrounderInput {
    /// Frames (`ObsBatch::pixels`).
    Pixels,
    /// The current state vector (`ObsBatch::state`).
    State,
    /// A window of W past states (`ObsBatch::window` and `window_mask`).
    StateWindow {
        /// The window length W.
        window: usize,
    },
    /// Nothing: the output does not depend on the observation.
    Nothing,
}

/// Turns observations into grounding vectors `c_t`.
///
/// The required core is four methods. A grounder that trains itself besides through the world
/// model implements [`GrounderTraining`] and returns it from [`Grounder::training`] and
/// [`Grounder::training_mut`]; one with a frozen part whose features a replay can store
/// implements [`FeatureCache`] and returns it from [`Grounder::cache`].
pub trait Grounder {
    /// The grounding dimension `d_g`.
    fn dim(&self) -> usize;
    /// What the grounder reads.
    fn input(&self) -> GrounderInput;
    /// `c_t` for every observation, `[N, d_g]`.
    fn ground(&self, obs: &ObsBatch) -> Result<Tensor>;
    /// The variables the world-model optimiser trains (e.g. `W_proj` and the LayerNorm);
    /// a frozen backbone's weights are never among them, nor variables the grounder trains
    /// with its own optimiser ([`GrounderTraining::step_own`]). The list must not change during
    /// a run: the optimiser is built once from it and checkpoints name its entries by position.
    fn vars(&self) -> Vec<Var>;
    /// [`Grounder::vars`] named by position, `{prefix}0`, `{prefix}1`, ...: the names under
    /// which agents store them in checkpoints and optimiser state.
    fn indexed_vars(&self, prefix: &str) -> Vec<(String, Var)> {
        self.vars()
            .into_iter()
            .enumerate()
            .map(|(i, v)| (format!("{prefix}{i}"), v))
            .collect()
    }
    /// The features a replay can cache for this grounder (`None`, the default: nothing to
    /// cache).
    fn cache(&self) -> Option<&dyn FeatureCache> {
        None
    }
    /// The grounder's own training hooks (`None`, the default: it trains only through the
    /// world model's gradients on [`Grounder::vars`]).
    fn training(&self) -> Option<&dyn GrounderTraining> {
        None
    }
    /// [`Grounder::training`], mutably.
    fn training_mut(&mut self) -> Option<&mut dyn GrounderTraining> {
        None
    }
}

/// The frozen part of a grounder (DINOv2's backbone Φ) whose features `[N, d_f]` a replay
/// computes once per observation and hands back in [`ObsBatch::features`], so that an update
/// never runs the backbone.
///
/// The features of an observation must not depend on the batch it is computed in (a replay
/// computes them row by row as steps arrive and in chunks when it refreshes), and `d_f` must
/// stay the same for the grounder's life (it is the replay's column width).
pub trait FeatureCache {
    /// The feature length `d_f` (DINOv2's CLS width).
    fn feature_dim(&self) -> usize;
    /// The features of a batch, detached.
    fn features(&self, obs: &ObsBatch) -> Result<Tensor>;
    /// Which function [`FeatureCache::features`] computes now (0, the default, for one that
    /// never changes). A grounder whose cached function changes bumps it (a distilling grounder
    /// that retired its teacher caches its frozen student's outputs from then on), and every
    /// row a replay stored under another generation is computed again.
    fn generation(&self) -> u64 {
        0
    }
}

/// How a grounder trains itself besides through the world model: a loss of its own, a
/// pretraining, its own optimiser and schedule, and their checkpointed state. Every method has
/// a default that does nothing, so an implementation overrides what it uses.
pub trait GrounderTraining {
    /// The grounder's own training loss on a batch (the MSAE's masked reconstruction, the
    /// VAE's ELBO, the student's distillation loss), which the agent adds to the world-model
    /// loss; `None` when there is none at this point of the run.
    fn aux_loss(&self, _obs: &ObsBatch, _noise: &mut crate::Noise) -> Result<Option<Tensor>> {
        Ok(None)
    }
    /// c_t ([`Grounder::ground`]'s output) and [`GrounderTraining::aux_loss`] from one shared
    /// forward pass, for an update, by a grounder whose loss and c_t share it (the MSAE, whose
    /// eq:msae reads c̃_t off the masked window its reconstruction loss is computed on).
    /// `None`, the default: the agent calls the two separately.
    fn ground_with_loss(
        &self,
        _obs: &ObsBatch,
        _noise: &mut crate::Noise,
    ) -> Result<Option<(Tensor, Tensor)>> {
        Ok(None)
    }
    /// The grounder's own pretraining, run once by the trainer before the first update on the
    /// states of the prefill's episodes (`episodes[e][t]` is the state vector at step t of
    /// episode e, normalised as the agent feeds them): the MSAE's masked-reconstruction
    /// pretraining on random-policy data. Returns the logged losses (oldest first), or `None`
    /// when there is nothing to pretrain.
    fn pretrain_on_episodes(
        &mut self,
        _episodes: &[Vec<Vec<f32>>],
        _steps: usize,
        _noise: &mut crate::Noise,
    ) -> Result<Option<Vec<f32>>> {
        Ok(None)
    }
    /// Steps the grounder's own optimiser, for variables trained at their own rate outside
    /// [`Grounder::vars`] (GIRL-Distill's student, Adam at 10⁻³), on the gradients of the
    /// update's backward pass (which included [`GrounderTraining::aux_loss`]). Called by the
    /// agent after the world-model step and before [`GrounderTraining::after_update`].
    fn step_own(&mut self, _grads: &GradStore) -> Result<()> {
        Ok(())
    }
    /// Called after each update with the env step count and the value of
    /// [`GrounderTraining::aux_loss`] (a distilling grounder decides here when to retire its
    /// teacher).
    fn after_update(&mut self, _env_step: u64, _aux_loss: Option<f64>) -> Result<()> {
        Ok(())
    }
    /// The grounder's state outside [`Grounder::vars`] as named tensors under `prefix` (its
    /// own variables and optimiser moments, a schedule's counters), for checkpoints; names are
    /// the same at every step of a run.
    fn state_tensors(&self, _prefix: &str) -> Result<Vec<(String, Tensor)>> {
        Ok(Vec::new())
    }
    /// Restores [`GrounderTraining::state_tensors`]; a missing or misshapen tensor is an
    /// error.
    fn load_state_tensors(
        &mut self,
        _prefix: &str,
        _tensors: &HashMap<String, Tensor>,
    ) -> Result<()> {
        Ok(())
    }
}

/// The trivial grounder: `c_t = 0`. Nothing is learned; compare `Constant` in girl-grounding.
#[derive(Clone, Copy, Debug)]
pub struct ZeroGrounder {
    /// `d_g`.
    pub dim: usize,
}

impl Grounder for ZeroGrounder {
    fn dim(&self) -> usize {
        self.dim
    }

    fn input(&self) -> GrounderInput {
        GrounderInput::Nothing
    }

    fn ground(&self, obs: &ObsBatch) -> Result<Tensor> {
        let n = obs.len()?;
        Ok(Tensor::zeros((n, self.dim), DType::F32, &obs.device())?)
    }

    fn vars(&self) -> Vec<Var> {
        Vec::new()
    }
}
