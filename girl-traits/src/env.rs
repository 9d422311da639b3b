//! The environment contract (gymnasium's `reset`/`step`), a vector form, and a trivial env.

use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::{BoxSpace, Error, ObservationSpace, PixelSpace, Result};

/// One frame, `height × width × channels` bytes in row-major HWC order, row 0 at the top.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Image {
    /// The frame's shape.
    pub space: PixelSpace,
    /// `space.len()` bytes.
    pub data: Vec<u8>,
}

/// One observation: a state vector, a frame, or both, as the env's [`ObservationSpace`] says.
#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct Observation {
    /// The state vector.
    pub state: Option<Vec<f32>>,
    /// The frame.
    pub pixels: Option<Image>,
}

/// Extra per-step information (gymnasium's `info`).
#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct Info {
    /// Task success, where the env defines it (Meta-World's `success`).
    pub success: Option<bool>,
    /// Other scalar diagnostics by name.
    pub values: BTreeMap<String, f64>,
}

/// What `step` returns.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Step {
    /// The observation after the action.
    pub obs: Observation,
    /// The reward for the transition.
    pub reward: f64,
    /// The episode reached a terminal state of the MDP.
    pub terminated: bool,
    /// The episode was cut by a time limit (or anything outside the MDP).
    pub truncated: bool,
    /// Extra information.
    pub info: Info,
}

impl Step {
    /// Whether the episode is over (`terminated || truncated`).
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// A reinforcement-learning environment with gymnasium's contract.
///
/// * `reset(Some(seed))` reseeds the env: two resets with the same seed give the same episode;
///   `reset(None)` continues the env's random stream.
/// * `step` before the first reset, or after a step that returned `terminated || truncated`,
///   is [`Error::NeedsReset`].
/// * Actions: a wrong length or a non-finite value is an error; finite values outside the
///   action box are clipped ([`BoxSpace::clip_action`]).
/// * A NaN or infinite observation or reward is reported as [`Error::Env`], never passed on.
pub trait Env {
    /// The env's id, e.g. `"native/reacher"`.
    fn id(&self) -> &str;
    /// What observations look like.
    fn observation_space(&self) -> &ObservationSpace;
    /// The continuous action box.
    fn action_space(&self) -> &BoxSpace;
    /// The time limit after which `step` returns `truncated = true`, if any.
    fn max_episode_steps(&self) -> Option<usize>;
    /// Starts an episode.
    fn reset(&mut self, seed: Option<u64>) -> Result<(Observation, Info)>;
    /// Applies one action.
    fn step(&mut self, action: &[f32]) -> Result<Step>;
}

/// Checks a state vector and reward for NaN/inf, naming the env and step.
pub fn check_finite_step(env: &str, step: usize, state: Option<&[f32]>, reward: f64) -> Result<()> {
    if !reward.is_finite() {
        return Err(Error::Env {
            env: env.to_string(),
            step,
            message: format!("reward is {reward}"),
        });
    }
    if let Some(s) = state {
        if let Some(i) = s.iter().position(|v| !v.is_finite()) {
            return Err(Error::Env {
                env: env.to_string(),
                step,
                message: format!("observation[{i}] is {}", s[i]),
            });
        }
    }
    Ok(())
}

/// N copies of an env stepped together, resetting each one as its episode ends.
///
/// Auto-reset follows gymnasium's "same-step" mode: when env `i` finishes, the step it returned
/// is kept in [`VecStep::steps`] (with the final observation) and the first observation of its
/// next episode is in [`VecStep::reset_obs`].
pub struct VecEnv<E> {
    envs: Vec<E>,
}

/// What [`VecEnv::step`] returns.
#[derive(Clone, Debug)]
pub struct VecStep {
    /// One step per env.
    pub steps: Vec<Step>,
    /// For envs whose episode ended, the first observation of the next one.
    pub reset_obs: Vec<Option<Observation>>,
}

impl<E: Env> VecEnv<E> {
    /// Wraps a non-empty set of envs.
    pub fn new(envs: Vec<E>) -> Result<Self> {
        if envs.is_empty() {
            return Err(Error::invalid("VecEnv", "needs at least one env"));
        }
        Ok(Self { envs })
    }

    /// The number of envs.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Always false: a `VecEnv` holds at least one env.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// The envs.
    pub fn envs(&self) -> &[E] {
        &self.envs
    }

    /// Resets every env; env `i` gets `seed + i` when a seed is given.
    pub fn reset(&mut self, seed: Option<u64>) -> Result<Vec<Observation>> {
        self.envs
            .iter_mut()
            .enumerate()
            .map(|(i, e)| Ok(e.reset(seed.map(|s| s.wrapping_add(i as u64)))?.0))
            .collect()
    }

    /// Steps every env with its action and resets the ones that finished.
    pub fn step(&mut self, actions: &[Vec<f32>]) -> Result<VecStep> {
        if actions.len() != self.envs.len() {
            return Err(Error::shape(
                "VecEnv actions",
                self.envs.len(),
                actions.len(),
            ));
        }
        let mut steps = Vec::with_capacity(actions.len());
        let mut reset_obs = Vec::with_capacity(actions.len());
        for (env, action) in self.envs.iter_mut().zip(actions) {
            let step = env.step(action)?;
            reset_obs.push(if step.done() {
                Some(env.reset(None)?.0)
            } else {
                None
            });
            steps.push(step);
        }
        Ok(VecStep { steps, reset_obs })
    }
}

/// A trivial env: a point on a line, `x ← clip(x + 0.1·a, −1, 1)`, reward `−|x|`,
/// truncated after 50 steps; state `[x]` and optionally an 8×8 grey frame with a bright column
/// at `x`. It exists to exercise the contract (and [`crate::testing::check_env`]).
#[derive(Clone, Debug)]
pub struct LineEnv {
    obs_space: ObservationSpace,
    act_space: BoxSpace,
    rng: ChaCha8Rng,
    x: f32,
    t: usize,
    live: bool,
}

impl LineEnv {
    /// The episode length.
    pub const HORIZON: usize = 50;

    /// A line env; with `pixels` it also renders 8×8 frames.
    pub fn new(pixels: bool) -> Self {
        Self {
            obs_space: ObservationSpace {
                state: Some(BoxSpace::uniform(1, -1.0, 1.0).expect("valid box")),
                pixels: pixels.then_some(PixelSpace {
                    height: 8,
                    width: 8,
                    channels: 1,
                }),
            },
            act_space: BoxSpace::uniform(1, -1.0, 1.0).expect("valid box"),
            rng: ChaCha8Rng::seed_from_u64(0),
            x: 0.0,
            t: 0,
            live: false,
        }
    }

    fn observe(&self) -> Observation {
        let pixels = self.obs_space.pixels.map(|space| {
            let col = (((self.x + 1.0) / 2.0) * 7.0).round() as usize;
            let mut data = vec![0u8; space.len()];
            for row in 0..space.height {
                data[row * space.width + col] = 255;
            }
            Image { space, data }
        });
        Observation {
            state: Some(vec![self.x]),
            pixels,
        }
    }
}

impl Env for LineEnv {
    fn id(&self) -> &str {
        "trivial/line"
    }

    fn observation_space(&self) -> &ObservationSpace {
        &self.obs_space
    }

    fn action_space(&self) -> &BoxSpace {
        &self.act_space
    }

    fn max_episode_steps(&self) -> Option<usize> {
        Some(Self::HORIZON)
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<(Observation, Info)> {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        self.x = self.rng.random_range(-1.0..=1.0);
        self.t = 0;
        self.live = true;
        Ok((self.observe(), Info::default()))
    }

    fn step(&mut self, action: &[f32]) -> Result<Step> {
        if !self.live {
            return Err(Error::NeedsReset {
                env: self.id().into(),
            });
        }
        let a = self.act_space.clip_action(self.id(), action)?;
        self.x = (self.x + 0.1 * a[0]).clamp(-1.0, 1.0);
        self.t += 1;
        let reward = -f64::from(self.x.abs());
        let truncated = self.t >= Self::HORIZON;
        self.live = !truncated;
        Ok(Step {
            obs: self.observe(),
            reward,
            terminated: false,
            truncated,
            info: Info::default(),
        })
    }
}
