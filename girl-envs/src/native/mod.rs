//! Native tasks on rapier3d: no Python, seeded and bit-for-bit deterministic.
//!
//! Each task is a [`Task`]: it builds a fresh physics world at every reset (so an episode
//! depends only on its seed, never on what ran before), applies the action before every
//! physics sub-step, and reads off observation and reward. [`NativeEnv`] turns a task into a
//! [`girl_traits::Env`]: action clipping, action repeat, the time limit, pixel rendering with
//! the ray-cast camera and distractor backgrounds, and NaN checks.

mod acrobot;
mod cheetah;
mod env;
mod finger;
mod manipulation;
mod reacher;
pub mod sim;

pub use acrobot::Acrobot;
pub use cheetah::Cheetah;
pub use env::NativeEnv;
pub use finger::Finger;
pub use manipulation::{Manipulation, ManipulationTask};
pub use reacher::Reacher;

use rand_chacha::ChaCha8Rng;

use crate::render::Camera;
use sim::Sim;

/// What a task declares about itself.
#[derive(Clone, Debug, PartialEq)]
pub struct TaskSpec {
    /// The registry id, e.g. `native/reacher`.
    pub id: &'static str,
    /// Action dimension; every native action box is `[−1, 1]^n`.
    pub action_dim: usize,
    /// Lower bounds of the state vector.
    pub state_low: Vec<f32>,
    /// Upper bounds of the state vector.
    pub state_high: Vec<f32>,
    /// Physics sub-steps per control step.
    pub substeps: usize,
    /// Episode length in control steps.
    pub episode_steps: usize,
}

/// The result of one control step.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Outcome {
    /// Reward of the control step.
    pub reward: f64,
    /// A terminal state of the MDP was reached.
    pub terminated: bool,
    /// Task success, where the task defines it.
    pub success: Option<bool>,
    /// Diagnostics for `Info::values`.
    pub values: Vec<(&'static str, f64)>,
}

/// A native task: physics, observation, reward and camera.
pub trait Task: Send {
    /// What the task declares.
    fn spec(&self) -> TaskSpec;
    /// Builds the world of a new episode, drawing the initial state from `rng`.
    fn build(&mut self, rng: &mut ChaCha8Rng) -> Sim;
    /// Applies a clipped action in `[−1, 1]^n` before one physics sub-step.
    fn apply(&mut self, sim: &mut Sim, action: &[f32]);
    /// Writes the state observation into `out` (cleared by the caller).
    fn observe(&self, sim: &Sim, out: &mut Vec<f32>);
    /// Reward and termination after a control step.
    fn evaluate(&mut self, sim: &Sim) -> Outcome;
    /// The camera for pixel observations.
    fn camera(&self, sim: &Sim) -> Camera;
    /// The task index within its multi-task suite, if it belongs to one.
    fn task_index(&self) -> Option<usize> {
        None
    }
}

/// Bounds helper: `n` entries in `[lo, hi]`.
pub(crate) fn bounds(parts: &[(usize, f32, f32)]) -> (Vec<f32>, Vec<f32>) {
    let mut low = Vec::new();
    let mut high = Vec::new();
    for (n, lo, hi) in parts {
        low.extend(std::iter::repeat_n(*lo, *n));
        high.extend(std::iter::repeat_n(*hi, *n));
    }
    (low, high)
}

/// A DMC-style tolerance: 1 inside `[lo, hi]`, falling off linearly to 0 over `margin` outside.
pub(crate) fn tolerance_linear(x: f64, lo: f64, hi: f64, margin: f64) -> f64 {
    if x >= lo && x <= hi {
        1.0
    } else if margin <= 0.0 {
        0.0
    } else {
        let d = if x < lo { lo - x } else { x - hi };
        (1.0 - d / margin).max(0.0)
    }
}
