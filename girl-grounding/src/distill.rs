//! GIRL-Distill (sec:distill): the DINOv2 teacher grounds until a student CNN has learned
//! `sg(W_proj Φ(o))` (eq:distill) well enough, then the teacher is retired.
//!
//! * Before `start_step` env steps only the teacher runs.
//! * From then on every [`Distilling::distill_step`] takes one Adam step (lr 10⁻³) on
//!   `L = mean_t ‖Φ̂_ζ(o_t) − sg(W_proj Φ(o_t))‖²₂` and feeds the loss to a
//!   [`DistillCriterion`]: the teacher retires at the `patience`-th consecutive loss below
//!   `τ_distill = 0.05` ("stays below").
//! * Two ways to drive it: [`Distilling::distill_step`] (loss, backward and step in one), or
//!   through the agent: `aux_loss` adds eq:distill to the update's loss, `step_own` steps the
//!   student's own Adam on that backward pass's gradients, and `after_update(env_step, loss)`
//!   starts distillation and applies the criterion. Either way the student trains with its own
//!   Adam at the paper's lr (10⁻³), never with the world model's optimiser, and `vars()` (what
//!   the world-model optimiser trains) is the projection's four variables at every step.
//! * `state_tensors` holds what a checkpoint needs beyond `vars()`: the student's weights, its
//!   Adam moments and the schedule (started, the current run below τ, the retirement step), so
//!   a run resumed before or after retirement continues exactly.
//! * After retirement `c = LN(Φ̂_ζ(o) + b_proj)` with the teacher's `b_proj` and LN, so `c`
//!   keeps the form of eq:ct with the student in place of `W_proj Φ`. The student is then
//!   frozen (no target any more); `b_proj` and the LN keep training.
//! * The replay caches the teacher's Φ(o) before retirement and the frozen student's `Φ̂_ζ(o)`
//!   after it ([`FeatureCache::generation`] 0, then 1; the agent recomputes the stored rows once
//!   when it changes), so after retirement an update runs neither the teacher nor the student.

use std::collections::HashMap;

use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor, Var};
use girl_nn::{restore_f64s, restore_tensor, Adam, AdamParams};
use girl_traits::{FeatureCache, Grounder, GrounderInput, GrounderTraining, ObsBatch};
use serde::{Deserialize, Serialize};

use crate::dinov2_grounder::{Dinov2Grounder, Dinov2GrounderConfig};
use crate::student::{StudentCnn, StudentConfig};
use crate::{GroundingError, Result};

/// When and how the student is trained and the teacher retired.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DistillConfig {
    /// Env steps before distillation starts (10⁵).
    pub start_step: u64,
    /// τ_distill (0.05).
    pub tau: f64,
    /// Consecutive distillation losses below τ needed to retire the teacher.
    pub patience: usize,
    /// Student Adam learning rate (10⁻³).
    pub lr: f64,
}

impl Default for DistillConfig {
    fn default() -> Self {
        Self {
            start_step: 100_000,
            tau: 0.05,
            patience: 100,
            lr: 1e-3,
        }
    }
}

impl DistillConfig {
    /// Rejects nonsense.
    pub fn validate(&self) -> Result<()> {
        if !crate::nn::positive(self.tau) || self.patience == 0 || !crate::nn::positive(self.lr) {
            return Err(GroundingError::invalid(
                "DistillConfig",
                "tau, patience and lr must be positive",
            ));
        }
        Ok(())
    }
}

/// The retirement rule on its own: after `start_step`, `patience` consecutive losses `< τ`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DistillCriterion {
    cfg: DistillConfig,
    below: usize,
    retired_at: Option<u64>,
}

impl DistillCriterion {
    /// A criterion that has seen nothing.
    pub fn new(cfg: DistillConfig) -> Self {
        Self {
            cfg,
            below: 0,
            retired_at: None,
        }
    }

    /// Feeds one distillation loss measured at `env_step`; returns true exactly once, at the
    /// observation that completes the criterion. Losses before `start_step` do not count; a
    /// non-finite loss resets the run.
    pub fn observe(&mut self, loss: f64, env_step: u64) -> bool {
        if self.retired_at.is_some() || env_step < self.cfg.start_step {
            return false;
        }
        if loss.is_finite() && loss < self.cfg.tau {
            self.below += 1;
        } else {
            self.below = 0;
        }
        if self.below >= self.cfg.patience {
            self.retired_at = Some(env_step);
            return true;
        }
        false
    }

    /// The env step at which the teacher was retired.
    pub fn retired_at(&self) -> Option<u64> {
        self.retired_at
    }

    /// The current run of losses below τ.
    pub fn run_below(&self) -> usize {
        self.below
    }
}

/// What one [`Distilling::distill_step`] did.
#[derive(Clone, Debug, PartialEq)]
pub struct DistillStep {
    /// The distillation loss, when a step was taken.
    pub loss: Option<f64>,
    /// Whether the teacher was retired by this step.
    pub retired_now: bool,
}

/// How to build a [`Distilling`] grounder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct DistillingConfig {
    /// The teacher.
    pub teacher: Dinov2GrounderConfig,
    /// The student.
    pub student: StudentConfig,
    /// The schedule.
    pub distill: DistillConfig,
}

impl DistillingConfig {
    /// Rejects nonsense.
    pub fn validate(&self) -> Result<()> {
        self.teacher.validate()?;
        self.student.validate()?;
        self.distill.validate()?;
        if self.student.d_g != self.teacher.d_g {
            return Err(GroundingError::invalid(
                "DistillingConfig",
                "student.d_g must equal teacher.d_g",
            ));
        }
        Ok(())
    }

    /// Loads the teacher and builds the grounder.
    pub fn build(&self, device: &Device) -> Result<Distilling> {
        self.validate()?;
        Distilling::new(
            self.teacher.build(device)?,
            &self.student,
            self.distill.clone(),
        )
    }
}

/// The teacher–student grounder of GIRL-Distill.
pub struct Distilling {
    teacher: Dinov2Grounder,
    student: StudentCnn,
    opt: Adam,
    criterion: DistillCriterion,
    active: bool,
}

impl std::fmt::Debug for Distilling {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Distilling")
            .field("criterion", &self.criterion)
            .finish_non_exhaustive()
    }
}

impl Distilling {
    /// A distilling grounder around `teacher`.
    pub fn new(
        teacher: Dinov2Grounder,
        student: &StudentConfig,
        cfg: DistillConfig,
    ) -> Result<Self> {
        cfg.validate()?;
        if student.d_g != teacher.dim() {
            return Err(GroundingError::invalid(
                "StudentConfig.d_g",
                format!("{} ≠ teacher d_g {}", student.d_g, teacher.dim()),
            ));
        }
        let student = StudentCnn::new(student, teacher.backbone().device())?;
        let named = student
            .vars()
            .into_iter()
            .enumerate()
            .map(|(i, v)| (i.to_string(), v))
            .collect();
        let opt = Adam::new(named, AdamParams::with_lr(cfg.lr))?;
        let active = cfg.start_step == 0;
        Ok(Self {
            teacher,
            student,
            opt,
            criterion: DistillCriterion::new(cfg),
            active,
        })
    }

    /// The teacher.
    pub fn teacher(&self) -> &Dinov2Grounder {
        &self.teacher
    }

    /// The student.
    pub fn student(&self) -> &StudentCnn {
        &self.student
    }

    /// The retirement rule and its state.
    pub fn criterion(&self) -> &DistillCriterion {
        &self.criterion
    }

    /// The env step at which the teacher was retired, if it was.
    pub fn retired_at(&self) -> Option<u64> {
        self.criterion.retired_at()
    }

    /// The first `cols` columns of cached rows `[N, feature_dim]` (the teacher's Φ(o) before
    /// retirement, the student's outputs after it).
    fn cached_columns(&self, f: &Tensor, cols: usize) -> girl_traits::Result<Tensor> {
        let width = FeatureCache::feature_dim(self);
        match f.dims() {
            &[n, d] if n > 0 && d == width => Ok(f.narrow(1, 0, cols)?.detach()),
            dims => Err(girl_traits::Error::invalid(
                "ObsBatch.features",
                format!("cached features {dims:?}, expected [N ≥ 1, {width}]"),
            )),
        }
    }

    /// The teacher's feature (CLS) width.
    fn teacher_width(&self) -> usize {
        FeatureCache::feature_dim(&self.teacher)
    }

    /// `Φ̂_ζ(o)` `[N, d_g]` of the frames in `obs`, detached.
    fn student_outputs(&self, obs: &ObsBatch) -> girl_traits::Result<Tensor> {
        let pixels = obs.pixels.as_ref().ok_or_else(|| {
            girl_traits::Error::invalid("ObsBatch.pixels", "the distilled grounder needs frames")
        })?;
        Ok(self.student.forward(pixels)?.detach())
    }

    /// eq:distill for frames `[N, C, H, W]`: `mean_t ‖Φ̂(o_t) − sg(W_proj Φ(o_t))‖²`.
    pub fn distill_loss(&self, pixels: &Tensor) -> Result<Tensor> {
        self.distill_loss_cached(pixels, None)
    }

    /// [`Distilling::distill_loss`] with the teacher's features Φ(o_t) taken from cached rows
    /// `[N, feature_dim]` when given (the teacher then does not run).
    pub fn distill_loss_cached(
        &self,
        pixels: &Tensor,
        features: Option<&Tensor>,
    ) -> Result<Tensor> {
        let phi = match features {
            Some(f) => self.cached_columns(f, self.teacher_width())?,
            None => self.teacher.features(pixels)?,
        };
        let target = self.teacher.projection().linear_no_bias(&phi)?.detach();
        let pred = self.student.forward(pixels)?;
        Ok((pred - target)?.sqr()?.sum(1)?.mean(0)?)
    }

    /// One distillation step at `env_step` on a batch of frames (nothing before `start_step`
    /// or after retirement).
    pub fn distill_step(&mut self, pixels: &Tensor, env_step: u64) -> Result<DistillStep> {
        if self.retired_at().is_some() || env_step < self.criterion.cfg.start_step {
            return Ok(DistillStep {
                loss: None,
                retired_now: false,
            });
        }
        let loss = self.distill_loss(pixels)?;
        let value = f64::from(loss.to_scalar::<f32>()?);
        girl_traits::ensure_finite("distillation loss", value)?;
        self.opt.step(&loss.backward()?)?;
        self.active = true;
        let retired_now = self.criterion.observe(value, env_step);
        Ok(DistillStep {
            loss: Some(value),
            retired_now,
        })
    }
}

impl Grounder for Distilling {
    fn dim(&self) -> usize {
        self.teacher.dim()
    }

    fn input(&self) -> GrounderInput {
        GrounderInput::Pixels
    }

    /// Before retirement the teacher's grounding (from cached features when given). After it
    /// `LN(Φ̂_ζ(o) + b_proj)`, with `Φ̂_ζ(o)` from the cached features when given (the student's
    /// outputs in their first `d_g` columns, [`FeatureCache::generation`] 1), else from the frames.
    fn ground(&self, obs: &ObsBatch) -> girl_traits::Result<Tensor> {
        if self.retired_at().is_none() {
            return match &obs.features {
                Some(f) => {
                    let phi = self.cached_columns(f, self.teacher_width())?;
                    Ok(self.teacher.project(&phi)?)
                }
                None => self.teacher.ground(obs),
            };
        }
        let y = match &obs.features {
            Some(f) => self.cached_columns(f, self.dim())?,
            None => self.student_outputs(obs)?,
        };
        Ok(self.teacher.projection().finish(&y)?)
    }

    /// `W_proj`, `b_proj` and the LN's affine parameters, before and after retirement (after
    /// it `W_proj` gets no gradient and the optimiser leaves it as it is). The student is not
    /// among them: it trains with its own Adam ([`GrounderTraining::step_own`]).
    fn vars(&self) -> Vec<Var> {
        self.teacher.projection().vars()
    }

    /// The teacher's features until the teacher retires, then the frozen student's outputs
    /// ([`FeatureCache::generation`] 0, then 1).
    fn cache(&self) -> Option<&dyn FeatureCache> {
        Some(self)
    }

    fn training(&self) -> Option<&dyn GrounderTraining> {
        Some(self)
    }

    fn training_mut(&mut self) -> Option<&mut dyn GrounderTraining> {
        Some(self)
    }
}

/// One column width for the grounder's life, `max(CLS width, d_g)`: a row holds the teacher's
/// Φ(o) before retirement and the student's `d_g` outputs after it, each followed by zeros to
/// the width, so that a replay keeps its layout and an update after retirement reads `Φ̂_ζ(o)`
/// from the replay instead of running the student on every frame of the batch.
impl FeatureCache for Distilling {
    /// `max(CLS width, d_g)`.
    fn feature_dim(&self) -> usize {
        self.teacher_width().max(self.dim())
    }

    /// `[Φ(o), 0]` before retirement, `[Φ̂_ζ(o), 0]` after it.
    fn features(&self, obs: &ObsBatch) -> girl_traits::Result<Tensor> {
        let y = if self.retired_at().is_none() {
            FeatureCache::features(&self.teacher, obs)?
        } else {
            self.student_outputs(obs)?
        };
        let (n, d) = y.dims2()?;
        let pad = FeatureCache::feature_dim(self) - d;
        if pad == 0 {
            return Ok(y);
        }
        let zeros = Tensor::zeros((n, pad), y.dtype(), y.device())?;
        Ok(Tensor::cat(&[&y, &zeros], 1)?)
    }

    fn generation(&self) -> u64 {
        u64::from(self.retired_at().is_some())
    }
}

impl GrounderTraining for Distilling {
    /// eq:distill while distillation runs (from `start_step` until retirement), else `None`.
    fn aux_loss(
        &self,
        obs: &ObsBatch,
        _noise: &mut girl_traits::Noise,
    ) -> girl_traits::Result<Option<Tensor>> {
        if !self.active || self.retired_at().is_some() {
            return Ok(None);
        }
        let pixels = obs.pixels.as_ref().ok_or_else(|| {
            girl_traits::Error::invalid("ObsBatch.pixels", "the distilled grounder needs frames")
        })?;
        Ok(Some(
            self.distill_loss_cached(pixels, obs.features.as_ref())?,
        ))
    }

    /// One step of the student's Adam while distillation runs (the gradients then hold
    /// eq:distill's; before the start and after retirement there is nothing to step).
    fn step_own(&mut self, grads: &GradStore) -> girl_traits::Result<()> {
        if self.active && self.retired_at().is_none() {
            self.opt.step(grads)?;
        }
        Ok(())
    }

    fn state_tensors(&self, prefix: &str) -> girl_traits::Result<Vec<(String, Tensor)>> {
        let mut out: Vec<(String, Tensor)> = self
            .student
            .vars()
            .into_iter()
            .enumerate()
            .map(|(i, v)| (format!("{prefix}student.{i}"), v.as_tensor().clone()))
            .collect();
        out.extend(self.opt.state(&format!("{prefix}student_opt."))?);
        let c = &self.criterion;
        let schedule = [
            f64::from(u8::from(self.active)),
            c.below as f64,
            c.retired_at.map_or(-1.0, |s| s as f64),
        ];
        out.push((
            format!("{prefix}distill_schedule"),
            Tensor::new(&schedule, &Device::Cpu)?,
        ));
        Ok(out)
    }

    fn load_state_tensors(
        &mut self,
        prefix: &str,
        tensors: &HashMap<String, Tensor>,
    ) -> girl_traits::Result<()> {
        for (i, v) in self.student.vars().into_iter().enumerate() {
            v.set(&restore_tensor(
                tensors,
                &format!("{prefix}student.{i}"),
                &v,
            )?)?;
        }
        self.opt
            .load_state(&format!("{prefix}student_opt."), tensors)?;
        let s = restore_f64s(tensors, &format!("{prefix}distill_schedule"))?;
        let [active, below, retired] = s[..] else {
            return Err(girl_traits::Error::shape("distill schedule", 3, s.len()));
        };
        if !(below >= 0.0 && below.fract() == 0.0 && (retired == -1.0 || retired >= 0.0)) {
            return Err(girl_traits::Error::invalid(
                "distill schedule",
                format!("{s:?} is not a schedule"),
            ));
        }
        self.active = active != 0.0;
        self.criterion.below = below as usize;
        self.criterion.retired_at = (retired >= 0.0).then_some(retired as u64);
        Ok(())
    }

    /// Starts distillation at `start_step` and feeds the loss to the retirement criterion.
    fn after_update(&mut self, env_step: u64, aux_loss: Option<f64>) -> girl_traits::Result<()> {
        if env_step >= self.criterion.cfg.start_step {
            self.active = true;
        }
        if let Some(l) = aux_loss {
            self.criterion.observe(l, env_step);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn switch_happens_exactly_when_the_criterion_holds() {
        let cfg = DistillConfig {
            start_step: 1000,
            tau: 0.05,
            patience: 3,
            lr: 1e-3,
        };
        let mut c = DistillCriterion::new(cfg);
        // Before the start step nothing counts, however small the loss.
        for s in 0..1000 {
            assert!(!c.observe(0.0, s));
        }
        assert_eq!(c.run_below(), 0);
        let losses = [
            0.01,
            0.02,
            0.06,
            0.04,
            0.049,
            0.05,
            0.01,
            f64::NAN,
            0.01,
            0.01,
            0.01,
            0.0,
        ];
        let mut fired = Vec::new();
        for (i, l) in losses.iter().enumerate() {
            if c.observe(*l, 1000 + i as u64) {
                fired.push(i);
            }
        }
        // Runs below τ: [0,1] broken by 0.06, [3,4] broken by 0.05 (not < τ), [6] broken by NaN,
        // then [8,9,10] completes at index 10.
        assert_eq!(fired, [10]);
        assert_eq!(c.retired_at(), Some(1010));
        assert!(!c.observe(0.0, 2000));
    }
}
