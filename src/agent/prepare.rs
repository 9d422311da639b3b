//! What the training loop asks of the agent besides `update` and `act`: the grounder's features
//! of an observation for the replay, the preparation before an update (the state normaliser
//! fitted on the prefill, the grounder's pretraining), and the open-loop drift on a replay.

use girl_rssm::{Observations, RollGrounding};
use girl_traits::{Error as TraitsError, FeatureCache, ObsBatch, Observation};
use serde::{Deserialize, Serialize};

use super::Agent;
use crate::batch::{flat_positions, ground, observations, sequence_batch, single};
use crate::normalise::StateNorm;
use crate::replay::Replay;
use crate::Result;

/// The observed prefix of an open-loop roll and of DFM (eq:dfm): the first 5 steps.
pub const OPEN_LOOP_PREFIX: usize = 5;

/// Open-loop predictions on one episode against what happened ([`Agent::replay_open_loop`]):
/// step `P + ℓ` of the episode for ℓ = 0..L, after the observed prefix of P = 5 steps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OpenLoopPrediction {
    /// What conditioned the prior.
    pub grounding: RollGrounding,
    /// The prefix P.
    pub prefix: usize,
    /// The rewards that came, `[L]`.
    pub reward_real: Vec<f32>,
    /// The reward head's predictions, `[L]`.
    pub reward_pred: Vec<f32>,
    /// The observed states `[L][d_s]`, normalised as the world model sees them (empty for
    /// pixel runs).
    pub state_real: Vec<Vec<f32>>,
    /// The state decoder's predictions, in the same units (empty for pixel runs).
    pub state_pred: Vec<Vec<f32>>,
    /// The drift `(1/K) Σ_k KL(q ‖ p_k)` of the rolled prior against the filtering posterior at
    /// each step (eq:dfm's per-step term).
    pub drift: Vec<f64>,
}

impl Agent {
    /// The grounder's cacheable features of one observation when the replay stores them
    /// (`layout().feature_dim > 0`): zeros when the grounder has no cache of that width; `None`
    /// when the replay stores none.
    pub fn replay_features(&self, obs: &Observation) -> Result<Option<Vec<f32>>> {
        let layout = self.layout();
        if layout.feature_dim == 0 {
            return Ok(None);
        }
        let Some(cache) = self
            .grounder()
            .cache()
            .filter(|c| c.feature_dim() == layout.feature_dim)
        else {
            return Ok(Some(vec![0.0; layout.feature_dim]));
        };
        let o = single(obs, layout, self.world_model().device())?;
        // the replay's push checks the row's length against the layout
        Ok(Some(cache_rows(cache, o)?))
    }

    /// Brings the cached features of `replays` to the grounder's current
    /// [`FeatureCache::generation`]: every stored row of a replay that holds another
    /// generation's (each replay once a distilling grounder has retired its teacher, and a
    /// replay loaded after that) is computed again, in runs of 256 rows, as [`Agent::update`]
    /// would otherwise compute them on every batch. Returns the rows recomputed.
    pub fn sync_replay_features(&self, replays: &mut [Replay]) -> Result<usize> {
        let layout = *self.layout();
        let Some(cache) = self
            .grounder()
            .cache()
            .filter(|c| layout.feature_dim > 0 && c.feature_dim() == layout.feature_dim)
        else {
            return Ok(0);
        };
        let generation = cache.generation();
        let dev = self.world_model().device().clone();
        let mut rows = 0;
        for r in replays
            .iter_mut()
            .filter(|r| r.feature_generation() != generation)
        {
            rows += r.len();
            r.refresh_features(generation, 256, |b| {
                cache_rows(cache, observations(b, &layout, &dev)?)
            })?;
        }
        Ok(rows)
    }

    /// Before an update: fits the state normaliser on `replays` while the agent wants one, and
    /// before the run's first update (`first`) runs the grounder's pretraining for
    /// `pretrain_steps` on the replays' state episodes. Returns the pretraining's logged losses
    /// when it ran.
    pub fn prepare_update(
        &mut self,
        replays: &[Replay],
        first: bool,
        pretrain_steps: usize,
    ) -> Result<Option<Vec<f32>>> {
        if self.wants_state_norm() {
            let refs: Vec<&Replay> = replays.iter().collect();
            self.set_state_norm(StateNorm::fit(&refs))?;
        }
        if !first || pretrain_steps == 0 {
            return Ok(None);
        }
        let episodes: Vec<Vec<Vec<f32>>> =
            replays.iter().flat_map(Replay::state_episodes).collect();
        self.pretrain_grounder(episodes, pretrain_steps)
    }

    /// Open-loop predictions on one episode stored in `held` (a replay of its own): a 5-step
    /// observed prefix, then the prior rolled for `min(horizon, length − 5)` steps on the
    /// episode's real actions, conditioned on the real `c_t` or on `Ψ(h_t)` (`grounding`), on a
    /// fixed noise stream of `task`, decoded to rewards and states beside the real ones: one
    /// prediction per entry of `groundings`, the episode prepared once. `None` for an episode
    /// shorter than 7 steps.
    pub fn replay_open_loop(
        &self,
        held: &Replay,
        task: usize,
        horizon: usize,
        groundings: &[RollGrounding],
    ) -> Result<Option<Vec<OpenLoopPrediction>>> {
        self.replay_open_loop_from(held, task, OPEN_LOOP_PREFIX, horizon, groundings)
    }

    /// [`Agent::replay_open_loop`] after an observed prefix of `prefix` steps (≥ 1) instead of
    /// 5: the roll starts from the filtering posterior at step `prefix − 1` and lasts
    /// `min(horizon, length − prefix)` steps, so a roll can start just before an event of the
    /// episode (a fall, a turn-over). `None` when the episode has fewer than `prefix + 2` steps.
    pub fn replay_open_loop_from(
        &self,
        held: &Replay,
        task: usize,
        prefix: usize,
        horizon: usize,
        groundings: &[RollGrounding],
    ) -> Result<Option<Vec<OpenLoopPrediction>>> {
        let Some(ep) = self.held_episode(held, prefix, horizon)? else {
            return Ok(None);
        };
        let model = self.world_model().detached()?;
        groundings
            .iter()
            .map(|&g| self.open_loop_prediction(&model, &ep, task, g))
            .collect::<Result<Vec<_>>>()
            .map(Some)
    }

    /// One open-loop prediction on a prepared episode.
    fn open_loop_prediction(
        &self,
        model: &girl_rssm::Rssm,
        ep: &HeldEpisode,
        task: usize,
        grounding: RollGrounding,
    ) -> Result<OpenLoopPrediction> {
        let (prefix, horizon, b, seq) = (ep.prefix, ep.horizon, &ep.batch, &ep.seq);
        let mut rng = girl_traits::Noise::new(task as u64);
        let layout = *self.layout();
        let ol = model.open_loop_with(seq, prefix, horizon, grounding, &mut rng)?;
        let feat = ol.feat()?.squeeze(0)?; // [L, F]
        let q = ol.posterior.dist.narrow(1, prefix, horizon)?;
        let drift = girl_traits::drift(&q, &ol.members)?
            .squeeze(0)?
            .to_dtype(candle_core::DType::F64)?
            .to_vec1::<f64>()?;
        let d = layout.state_dim;
        let (state_real, state_pred) = match model.decode_state(&feat)? {
            Some(p) if d > 0 => (
                b.states[prefix * d..(prefix + horizon) * d]
                    .chunks(d)
                    .map(<[f32]>::to_vec)
                    .collect(),
                p.to_vec2::<f32>()?,
            ),
            _ => (Vec::new(), Vec::new()),
        };
        Ok(OpenLoopPrediction {
            grounding,
            prefix,
            reward_real: b.rewards[prefix..prefix + horizon].to_vec(),
            reward_pred: model.reward(&feat)?.to_vec1::<f32>()?,
            state_real,
            state_pred,
            drift,
        })
    }

    /// DFM (eq:dfm) on one episode stored in `held` (a replay of its own, never trained on):
    /// a 5-step observed prefix, then an open-loop roll of `min(horizon, length − 5)` steps on a
    /// fixed noise stream of `task`, so that measuring it moves no training RNG. `None` for an
    /// episode shorter than 7 steps.
    pub fn replay_dfm(
        &self,
        held: &Replay,
        task: usize,
        horizon: usize,
    ) -> Result<Option<girl_rssm::Dfm>> {
        Ok(self
            .replay_dfm_with(held, task, horizon, &[RollGrounding::Real])?
            .and_then(|d| d.into_iter().next()))
    }

    /// [`Agent::replay_dfm`] once per entry of `groundings` (on `Ψ(h)`: the drift of
    /// imagination's rolls), the episode prepared once, each roll on the same noise stream.
    pub fn replay_dfm_with(
        &self,
        held: &Replay,
        task: usize,
        horizon: usize,
        groundings: &[RollGrounding],
    ) -> Result<Option<Vec<girl_rssm::Dfm>>> {
        let Some(ep) = self.held_episode(held, OPEN_LOOP_PREFIX, horizon)? else {
            return Ok(None);
        };
        let model = self.world_model();
        groundings
            .iter()
            .map(|&g| {
                let mut rng = girl_traits::Noise::new(task as u64);
                Ok(model.dfm_with(&ep.seq, ep.prefix, ep.horizon, g, &mut rng)?)
            })
            .collect::<Result<Vec<_>>>()
            .map(Some)
    }

    /// The whole episode stored in `held` as the world model reads it (normalised, grounded),
    /// with the prefix and the horizon `min(horizon, length − prefix)` of an open-loop roll
    /// on it; `None` for an episode shorter than `prefix + 2` steps.
    fn held_episode(
        &self,
        held: &Replay,
        prefix: usize,
        horizon: usize,
    ) -> Result<Option<HeldEpisode>> {
        let len = held.len();
        if prefix == 0 {
            return Err(TraitsError::invalid(
                "open_loop",
                "the observed prefix needs at least one step",
            )
            .into());
        }
        if len < prefix + 2 {
            return Ok(None);
        }
        let b = held.window(0, len)?;
        let b = self.normalised_batch(&b).into_owned();
        let dev = self.world_model().device().clone();
        let layout = *self.layout();
        let obs = observations(&b, &layout, &dev)?;
        let c = ground(self.grounder(), &b, &obs, &layout, &dev)?.detach();
        let seq = sequence_batch(&b, &layout, obs, c, self.tasks > 1, &dev)?;
        Ok(Some(HeldEpisode {
            prefix,
            horizon: horizon.min(len - prefix),
            batch: b,
            seq,
        }))
    }
}

/// [`Agent::held_episode`]'s result.
struct HeldEpisode {
    prefix: usize,
    horizon: usize,
    /// The normalised rows.
    batch: crate::replay::Batch,
    seq: girl_rssm::SequenceBatch,
}

/// The cached features of observations `[B, T, ...]`, flattened to `B·T` rows.
fn cache_rows(cache: &dyn FeatureCache, o: Observations) -> Result<Vec<f32>> {
    let batch = ObsBatch {
        pixels: flat_positions(o.pixels.as_ref())?,
        state: flat_positions(o.state.as_ref())?,
        ..ObsBatch::default()
    };
    Ok(cache.features(&batch)?.flatten_all()?.to_vec1::<f32>()?)
}
