//! What the training loop asks of the agent besides `update` and `act`: the grounder's features
//! of an observation for the replay, the preparation before an update (the state normaliser
//! fitted on the prefill, the grounder's pretraining), and the open-loop drift on a replay.

use candle_core::Tensor;
use girl_traits::{ObsBatch, Observation};

use super::Agent;
use crate::batch::{ground, observations, sequence_batch, single};
use crate::normalise::StateNorm;
use crate::replay::Replay;
use crate::Result;

impl Agent {
    /// The grounder's cacheable features of one observation when the replay stores them
    /// (`layout().feature_dim > 0`): zeros once the grounder no longer reads them (a retired
    /// teacher); `None` when the replay stores none.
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
        let flat = |t: Option<Tensor>| -> Result<Option<Tensor>> {
            Ok(match t {
                Some(t) => {
                    let dims = t.dims()[1..].to_vec();
                    Some(t.reshape(dims)?)
                }
                None => None,
            })
        };
        let batch = ObsBatch {
            pixels: flat(o.pixels)?,
            state: flat(o.state)?,
            ..ObsBatch::default()
        };
        // the replay's push checks the row's length against the layout
        Ok(Some(
            cache.features(&batch)?.flatten_all()?.to_vec1::<f32>()?,
        ))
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
        let len = held.len();
        let prefix = 5usize;
        if len < prefix + 2 {
            return Ok(None);
        }
        let horizon = horizon.min(len - prefix);
        let mut rng = girl_traits::Noise::new(task as u64);
        let b = held.window(0, len)?;
        let b = self.normalised_batch(&b);
        let dev = self.world_model().device().clone();
        let layout = *self.layout();
        let obs = observations(&b, &layout, &dev)?;
        let c = ground(self.grounder(), &b, &obs, &layout, &dev)?.detach();
        let seq = sequence_batch(&b, &layout, obs, c, self.tasks > 1, &dev)?;
        Ok(Some(
            self.world_model().dfm(&seq, prefix, horizon, &mut rng)?,
        ))
    }
}
