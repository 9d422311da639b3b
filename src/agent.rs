//! The GIRL agent: world model + grounder + trust region + actor–critic, and one training
//! update (alg:girl's inner loop).

use std::borrow::Cow;
use std::collections::HashMap;

use candle_core::{Device, Tensor, Var};
use girl_nn::{restore_tensor, Adam, AdamParams};
use girl_rssm::{LatentState, Rssm};
use girl_traits::{
    ensure_finite, EigEstimator, Error as TraitsError, Grounder, Noise, Observation,
};
use girl_trust::{PerTask, Region};
use serde::{Deserialize, Serialize};

use crate::actor_critic::ActorCritic;
use crate::batch::single;
use crate::normalise::{StateNorm, StateTail};
use crate::replay::{Batch, Replay, StepLayout};
use crate::Result;

mod prepare;
pub use prepare::{OpenLoopPrediction, OPEN_LOOP_PREFIX};
mod update;

/// Settings of one training update that are not the parts' own.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UpdateConfig {
    /// World-model (and grounder head) learning rate (6·10⁻⁴).
    pub wm_lr: f64,
    /// World-model gradient-norm clip (100).
    pub wm_grad_clip: f64,
    /// Imagination horizon H (15).
    pub horizon: usize,
    /// Intrinsic-reward weight α: imagined rewards are `r + α·EIG` (0.01; 0 for GIRL-NoIntrinsic).
    pub intrinsic: f64,
    /// How EIG is estimated for the intrinsic reward.
    pub intrinsic_eig: EigEstimator,
    /// Normalise state observations with statistics of the prefill data (see
    /// [`crate::normalise`]); the trainer fits them before the first update. True.
    pub normalise_states: bool,
    /// Fit again, at every episode end and from the whole replay, the state dimensions the
    /// prefill did not scale ([`StateNorm::refit`]: constant in it, or spread wider over the
    /// episode starts); false keeps the prefill's fit for the run. True.
    pub refit_unscaled_states: bool,
    /// What a normalised state past ±10 fitted stds reads as ([`StateTail`]; a running
    /// cheetah's speed, a swung-up pole's angle): `squash` (logarithmic past the clip, the
    /// default), `refit` (clipped, and the dimension fitted again on the replay, with
    /// `refit_unscaled_states`) or `clip`. A config written before this field reads as `clip`,
    /// so a resumed run keeps the rule it started with.
    #[serde(default)]
    pub state_tail: StateTail,
}

impl Default for UpdateConfig {
    fn default() -> Self {
        Self {
            wm_lr: 6e-4,
            wm_grad_clip: 100.0,
            horizon: 15,
            intrinsic: 0.01,
            intrinsic_eig: EigEstimator::Bhattacharyya,
            normalise_states: true,
            refit_unscaled_states: true,
            state_tail: StateTail::Squash,
        }
    }
}

impl UpdateConfig {
    /// Rejects nonsense before a run starts.
    pub fn validate(&self) -> Result<()> {
        if ensure_finite("wm_lr", self.wm_lr)? <= 0.0
            || ensure_finite("wm_grad_clip", self.wm_grad_clip)? <= 0.0
        {
            return Err(
                TraitsError::invalid("update", "wm_lr and wm_grad_clip must be positive").into(),
            );
        }
        if self.horizon == 0 {
            return Err(TraitsError::invalid("update.horizon", "must be at least 1").into());
        }
        if ensure_finite("intrinsic", self.intrinsic)? < 0.0 {
            return Err(TraitsError::invalid("update.intrinsic", "must be ≥ 0").into());
        }
        Ok(())
    }
}

/// The parts an [`Agent`] composes: one implementation per role.
pub struct AgentParts {
    /// The world model.
    pub world_model: Rssm,
    /// The grounder (any [`Grounder`]).
    pub grounder: Box<dyn Grounder>,
    /// One trust region per task.
    pub trust: PerTask<Region>,
    /// The actor–critic.
    pub actor_critic: ActorCritic,
}

/// The agent's parts and training state.
pub struct Agent {
    wm: Rssm,
    wm_opt: Adam,
    grounder: Box<dyn Grounder>,
    trust: PerTask<Region>,
    ac: ActorCritic,
    layout: StepLayout,
    cfg: UpdateConfig,
    tasks: usize,
    noise: Noise,
    policy_noise: Noise,
    state_norm: Option<StateNorm>,
}

/// What [`Agent::act`] moves in an agent besides its [`ActState`]: the posterior's and the
/// policy's noise streams ([`Agent::streams`]). Acting leaves every weight and the actor
/// head's power-iteration vector as they are.
#[derive(Clone, Debug)]
pub struct ActingStreams {
    noise: girl_traits::NoiseState,
    policy_noise: girl_traits::NoiseState,
}

/// What the agent keeps between env steps while acting.
#[derive(Clone, Debug)]
pub struct ActState {
    latent: LatentState,
    prev_action: Vec<f32>,
}

fn one_hot(tasks: &[usize], k: usize, device: &Device) -> Result<Tensor> {
    let mut v = vec![0f32; tasks.len() * k];
    for (i, &t) in tasks.iter().enumerate() {
        v[i * k + t] = 1.0;
    }
    Ok(Tensor::from_vec(v, (tasks.len(), k), device)?)
}

impl Agent {
    /// Composes an agent from its parts. `tasks` is 1 for single-task runs; the world model's
    /// config and the actor–critic's FiLM must agree with it.
    pub fn new(
        parts: AgentParts,
        layout: StepLayout,
        cfg: UpdateConfig,
        tasks: usize,
        seed: u64,
    ) -> Result<Self> {
        let AgentParts {
            world_model: wm,
            grounder,
            trust,
            actor_critic: ac,
        } = parts;
        cfg.validate()?;
        if grounder.dim() != wm.config().d_g {
            return Err(TraitsError::shape(
                "grounder output vs world-model d_g",
                wm.config().d_g,
                grounder.dim(),
            )
            .into());
        }
        if trust.tasks() != tasks {
            return Err(TraitsError::invalid(
                "trust region",
                format!("{} task regions for {tasks} tasks", trust.tasks()),
            )
            .into());
        }
        let mut named: Vec<(String, Var)> = wm
            .vars()
            .iter()
            .map(|(k, v)| (format!("wm.{k}"), v.clone()))
            .collect();
        named.extend(grounder.indexed_vars("grounder."));
        let wm_opt = Adam::new(named, AdamParams::with_lr(cfg.wm_lr))?;
        Ok(Self {
            wm,
            wm_opt,
            grounder,
            trust,
            ac,
            layout,
            cfg,
            tasks,
            noise: Noise::new(seed ^ 0x5eed),
            policy_noise: Noise::new(seed ^ 0xac7),
            state_norm: None,
        })
    }

    /// The world model.
    pub fn world_model(&self) -> &Rssm {
        &self.wm
    }

    /// The grounder.
    pub fn grounder(&self) -> &dyn Grounder {
        self.grounder.as_ref()
    }

    /// The trust regions (one per task).
    pub fn trust(&self) -> &PerTask<Region> {
        &self.trust
    }

    /// The replay layout the agent reads.
    pub fn layout(&self) -> &StepLayout {
        &self.layout
    }

    /// The state normaliser, once fitted.
    pub fn state_norm(&self) -> Option<&StateNorm> {
        self.state_norm.as_ref()
    }

    /// Sets the state normaliser (the trainer fits it on the prefill data; `None` feeds raw
    /// states). Its dimension must match the layout's.
    pub fn set_state_norm(&mut self, norm: Option<StateNorm>) -> Result<()> {
        if let Some(n) = &norm {
            if n.dim() != self.layout.state_dim || n.std.len() != n.dim() {
                return Err(TraitsError::shape(
                    "state normaliser",
                    self.layout.state_dim,
                    (n.mean.len(), n.std.len()),
                )
                .into());
            }
        }
        self.state_norm = norm;
        Ok(())
    }

    /// Runs the grounder's own pretraining ([`girl_traits::GrounderTraining::pretrain_on_episodes`]) on state
    /// episodes, normalised first by the agent's state normaliser when it has one. Returns the
    /// logged losses, `None` when the grounder has no pretraining.
    pub fn pretrain_grounder(
        &mut self,
        mut episodes: Vec<Vec<Vec<f32>>>,
        steps: usize,
    ) -> Result<Option<Vec<f32>>> {
        for s in episodes.iter_mut().flatten() {
            self.normalise_in_place(s);
        }
        match self.grounder.training_mut() {
            Some(t) => Ok(t.pretrain_on_episodes(&episodes, steps, &mut self.noise)?),
            None => Ok(None),
        }
    }

    /// States rows normalised in place by the state normaliser (unchanged without one). The
    /// world model, the grounder and the policy read states only through this and the two
    /// helpers below, so that they all see the same scale.
    pub(crate) fn normalise_in_place(&self, states: &mut [f32]) {
        if let Some(n) = &self.state_norm {
            n.apply(states, self.cfg.state_tail);
        }
    }

    /// `obs` with its state normalised (borrowed when there is nothing to change).
    pub(crate) fn normalised_obs<'a>(&self, obs: &'a Observation) -> Cow<'a, Observation> {
        match (&self.state_norm, &obs.state) {
            (Some(_), Some(_)) => {
                let mut o = obs.clone();
                if let Some(s) = o.state.as_mut() {
                    self.normalise_in_place(s);
                }
                Cow::Owned(o)
            }
            _ => Cow::Borrowed(obs),
        }
    }

    /// `batch` with its states and history states normalised (borrowed without a normaliser).
    pub(crate) fn normalised_batch<'a>(&self, batch: &'a Batch) -> Cow<'a, Batch> {
        if self.state_norm.is_none() {
            return Cow::Borrowed(batch);
        }
        let mut b = batch.clone();
        self.normalise_in_place(&mut b.states);
        self.normalise_in_place(&mut b.history_states);
        Cow::Owned(b)
    }

    /// At an episode end: fits again, from every state `replays` hold, the dimensions of the
    /// state normaliser that the prefill did not scale ([`StateNorm::refit_from`]), when the
    /// config asks for it ([`UpdateConfig::refit_unscaled_states`]); under [`StateTail::Refit`]
    /// the finished episode (its `rows` newest rows in `replays[task]`) is tested for
    /// saturation. Returns whether anything was fitted.
    pub fn refit_state_norm(&mut self, replays: &[Replay], task: usize, rows: usize) -> bool {
        if !self.cfg.refit_unscaled_states {
            return false;
        }
        let Some(n) = &mut self.state_norm else {
            return false;
        };
        let episode = match (self.cfg.state_tail, replays.get(task)) {
            (StateTail::Refit, Some(r)) => r.recent_states(rows),
            _ => Vec::new(),
        };
        let refs: Vec<&Replay> = replays.iter().collect();
        n.refit_from(&refs, &episode)
    }

    /// Whether the agent wants a state normaliser fitted and has none yet.
    pub fn wants_state_norm(&self) -> bool {
        self.cfg.normalise_states && self.layout.state_dim > 0 && self.state_norm.is_none()
    }

    /// Rows of history a replay batch should carry before each sequence: W − 1 for a grounder
    /// that reads a window of W states (the MSAE), so that its c_t at a sequence's first
    /// positions is the one it gives while acting; 0 otherwise.
    pub fn history_rows(&self) -> usize {
        match self.grounder.input() {
            girl_traits::GrounderInput::StateWindow { window } => window.saturating_sub(1),
            _ => 0,
        }
    }

    fn multitask(&self) -> bool {
        self.tasks > 1
    }

    /// A fresh acting state (zero latent, zero previous action).
    pub fn act_state(&self) -> Result<ActState> {
        Ok(ActState {
            latent: self.wm.initial_state(1)?,
            prev_action: vec![0.0; self.layout.action_dim],
        })
    }

    /// Filters one observation into the acting state and returns the action for it: a sample
    /// when `explore`, the mode otherwise. `is_first` resets the state.
    pub fn act(
        &mut self,
        state: &mut ActState,
        obs: &Observation,
        is_first: bool,
        task: usize,
        explore: bool,
    ) -> Result<Vec<f32>> {
        let dev = self.wm.device().clone();
        let obs = self.normalised_obs(obs);
        let o = single(&obs, &self.layout, &dev)?;
        let prev = Tensor::from_vec(state.prev_action.clone(), (1, self.layout.action_dim), &dev)?;
        let first = Tensor::new(&[if is_first { 1f32 } else { 0.0 }], &dev)?;
        state.latent = self
            .wm
            .observe_step(&state.latent, &prev, &o, &first, &mut self.noise)?;
        let feat = state.latent.feat()?;
        let onehot = self
            .multitask()
            .then(|| one_hot(&[task], self.tasks, &dev))
            .transpose()?;
        let (a, _) = self
            .ac
            .act(&feat, onehot.as_ref(), &mut self.policy_noise, explore)?;
        let a = a.flatten_all()?.to_vec1::<f32>()?;
        state.prev_action = a.clone();
        Ok(a)
    }

    /// What acting moves besides the acting state: the two noise streams (to set aside around
    /// evaluation, which must not move training).
    pub fn streams(&self) -> Result<ActingStreams> {
        Ok(ActingStreams {
            noise: self.noise.state(),
            policy_noise: self.policy_noise.state(),
        })
    }

    /// Sets both acting streams to ones drawn from `seed` alone, so that what acting does next
    /// (the posterior's samples, the policy's) depends on `seed` and not on what was played
    /// before: a held-out evaluation episode is then the same whichever episodes came before
    /// it (the streams are [`Agent::streams`], to set aside around it).
    pub fn seed_streams(&mut self, seed: u64) {
        self.noise = Noise::new(seed ^ 0x6f62_7365_7276_6521);
        self.policy_noise = Noise::new(seed ^ 0x706f_6c69_6379_2121);
    }

    /// Restores [`Agent::streams`].
    pub fn restore_streams(&mut self, s: &ActingStreams) -> Result<()> {
        self.noise = Noise::from_state(&s.noise);
        self.policy_noise = Noise::from_state(&s.policy_noise);
        Ok(())
    }

    /// Every tensor of the agent's state, for a checkpoint.
    pub fn tensors(&self) -> Result<Vec<(String, Tensor)>> {
        let mut out: Vec<(String, Tensor)> = self
            .wm
            .vars()
            .iter()
            .map(|(k, v)| (format!("wm.{k}"), v.as_tensor().clone()))
            .collect();
        out.extend(
            self.grounder
                .indexed_vars("grounder.")
                .into_iter()
                .map(|(k, v)| (k, v.as_tensor().clone())),
        );
        if let Some(t) = self.grounder.training() {
            out.extend(t.state_tensors("grounder.")?);
        }
        out.extend(self.wm_opt.state("opt.wm.")?);
        out.extend(self.ac.state()?);
        Ok(out)
    }

    /// Restores [`Agent::tensors`].
    pub fn load_tensors(&mut self, t: &HashMap<String, Tensor>) -> Result<()> {
        let get = |key: &str, like: &Var| restore_tensor(t, key, like);
        let wm: Vec<(String, Var)> = self
            .wm
            .vars()
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        for (k, v) in &wm {
            v.set(&get(&format!("wm.{k}"), v)?)?;
        }
        for (k, v) in self.grounder.indexed_vars("grounder.") {
            v.set(&get(&k, &v)?)?;
        }
        if let Some(g) = self.grounder.training_mut() {
            g.load_state_tensors("grounder.", t)?;
        }
        self.wm_opt.load_state("opt.wm.", t)?;
        self.ac.load_state(t)?;
        Ok(())
    }

    /// The JSON-side state: trust regions, return normaliser, RNG streams.
    pub fn json_state(&self) -> AgentState {
        AgentState {
            trust: self.trust.clone(),
            return_norm: self.ac.return_norm().clone(),
            noise: self.noise.state(),
            policy_noise: self.policy_noise.state(),
            state_norm: self.state_norm.clone(),
            entropy_temperature: self
                .ac
                .config()
                .entropy_target
                .map(|_| self.ac.temperature()),
        }
    }

    /// Restores [`Agent::json_state`].
    pub fn load_json_state(&mut self, s: AgentState) -> Result<()> {
        if s.trust.tasks() != self.tasks {
            return Err(TraitsError::invalid(
                "checkpoint",
                format!(
                    "{} trust regions saved, {} tasks now",
                    s.trust.tasks(),
                    self.tasks
                ),
            )
            .into());
        }
        self.trust = s.trust;
        self.ac.set_return_norm(s.return_norm);
        self.noise = Noise::from_state(&s.noise);
        self.policy_noise = Noise::from_state(&s.policy_noise);
        // a tuned temperature goes on from the checkpoint; a run that turns a target on at a
        // resume starts it at `entropy`, one that turns it off goes back to `entropy`
        if let (Some(t), Some(_)) = (s.entropy_temperature, self.ac.config().entropy_target) {
            self.ac.set_temperature(t)?;
        }
        self.set_state_norm(s.state_norm)
    }
}

/// The serialisable non-tensor state of an [`Agent`].
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct AgentState {
    /// Trust regions.
    pub trust: PerTask<Region>,
    /// The actor's return normaliser.
    pub return_norm: crate::returns::ReturnNorm,
    /// The world model's noise stream.
    pub noise: girl_traits::NoiseState,
    /// The policy's noise stream.
    pub policy_noise: girl_traits::NoiseState,
    /// The state normaliser (absent before the first update, or when disabled).
    #[serde(default)]
    pub state_norm: Option<StateNorm>,
    /// The actor's tuned entropy temperature (absent without `actor_critic.entropy_target`).
    #[serde(default)]
    pub entropy_temperature: Option<f64>,
}
