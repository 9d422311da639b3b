//! One episode driver for every episode a run plays: training (random prefill, then the
//! actor's samples), evaluation and held-out rollouts (the actor's mode). The driver resets the
//! env, picks each action by the [`PolicyMode`] its callback returns, steps, and hands every
//! observation to the callback — the reset's first, then one per step — which stores it,
//! updates, or logs.

use girl_traits::{Env, Observation};
use rand::Rng;

use crate::agent::Agent;
use crate::Result;

/// How the driver picks the next action.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PolicyMode {
    /// Uniformly from the action space (the prefill).
    Random,
    /// A sample of the actor (training).
    Explore,
    /// The actor's mode (evaluation).
    Greedy,
}

/// One observation as the driver hands it to its callback, with how it was reached.
#[derive(Clone, Copy, Debug)]
pub struct Transition<'a> {
    /// The observation.
    pub obs: &'a Observation,
    /// The action that led to it (zeros after the reset).
    pub action: &'a [f32],
    /// The reward of that step (0 after the reset).
    pub reward: f64,
    /// Whether this is the reset's observation.
    pub first: bool,
    /// Whether the env terminated here (not a time limit).
    pub terminal: bool,
}

/// A finished episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeOutcome {
    /// The undiscounted return.
    pub ret: f64,
    /// Env steps taken.
    pub length: usize,
    /// Whether the env reported success at any step; `None` when it never reports it.
    pub success: Option<bool>,
}

impl EpisodeOutcome {
    /// The episode as evaluators read it.
    pub fn episode(&self, task: usize) -> girl_traits::Episode {
        girl_traits::Episode {
            ret: self.ret,
            length: self.length,
            success: self.success,
            task: Some(task),
        }
    }
}

/// Plays one episode of `env` for `task` from `reset(seed)`. `on_step` sees the reset's
/// observation and then every step's, and returns the mode of the next action; random actions
/// draw from `rng`, the actor's from the agent's own streams.
pub fn run_episode<R: Rng>(
    env: &mut dyn Env,
    agent: &mut Agent,
    task: usize,
    seed: u64,
    rng: &mut R,
    mut on_step: impl FnMut(&mut Agent, &Transition<'_>) -> Result<PolicyMode>,
) -> Result<EpisodeOutcome> {
    let (mut obs, _) = env.reset(Some(seed))?;
    let zeros = vec![0.0; agent.layout().action_dim];
    let reset = Transition {
        obs: &obs,
        action: &zeros,
        reward: 0.0,
        first: true,
        terminal: false,
    };
    let mut mode = on_step(agent, &reset)?;
    let mut act_state = agent.act_state()?;
    let mut out = EpisodeOutcome {
        ret: 0.0,
        length: 0,
        success: None,
    };
    let mut first = true;
    loop {
        let action = match mode {
            PolicyMode::Random => env.action_space().sample(rng),
            PolicyMode::Explore | PolicyMode::Greedy => {
                let explore = mode == PolicyMode::Explore;
                agent.act(&mut act_state, &obs, first, task, explore)?
            }
        };
        first = false;
        let step = env.step(&action)?;
        out.length += 1;
        out.ret += step.reward;
        if let Some(s) = step.info.success {
            out.success = Some(out.success.unwrap_or(false) || s);
        }
        let t = Transition {
            obs: &step.obs,
            action: &action,
            reward: step.reward,
            first: false,
            terminal: step.terminated,
        };
        mode = on_step(agent, &t)?;
        if step.done() {
            return Ok(out);
        }
        obs = step.obs;
    }
}
