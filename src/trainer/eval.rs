//! Evaluation: held-out episodes with the actor's mode through the one episode driver, their
//! metrics through an [`Evaluator`], and DFM on the held-out episodes; on request each episode
//! as it was played ([`EpisodeTrace`]). Nothing here touches the training replay or the
//! training RNG streams.

use std::collections::BTreeMap;

use girl_rssm::RollGrounding;
use girl_traits::{ensure_finite, Episode, Error as TraitsError, Evaluator, Metrics, Noise};

use serde::{Deserialize, Serialize};

use super::rundir::store;
use super::Trainer;
use crate::episode::{run_episode, EpisodeOutcome, PolicyMode, Transition};
use crate::replay::{Replay, ReplayConfig};
use crate::Result;

/// The evaluation metrics of a run's held-out episodes, given task-major with the same number
/// per task: `return_task{t}_ep{e}`, `return_task{t}` (the task's mean), `success_task{t}` and
/// `success_rate` (over the episodes whose env reports success) and `eval_return` (the mean
/// over all episodes).
#[derive(Clone, Copy, Debug)]
pub struct EvalReport {
    /// Episodes per task.
    pub episodes_per_task: usize,
}

impl Evaluator for EvalReport {
    type Input = [Episode];

    fn evaluate(&self, episodes: &[Episode]) -> girl_traits::Result<Metrics> {
        let per = self.episodes_per_task;
        if per == 0 || episodes.is_empty() || episodes.len() % per != 0 {
            return Err(TraitsError::invalid(
                "evaluation episodes",
                format!("{} episodes in tasks of {per}", episodes.len()),
            ));
        }
        let mut m = Metrics::new();
        let (mut sum, mut succ, mut succ_n) = (0.0, 0.0, 0.0);
        for (task, eps) in episodes.chunks(per).enumerate() {
            let (mut task_ret, mut task_succ, mut task_succ_n) = (0.0, 0.0, 0.0);
            for (ep, e) in eps.iter().enumerate() {
                let ret = ensure_finite("episode return", e.ret)?;
                sum += ret;
                task_ret += ret;
                if let Some(s) = e.success {
                    succ += f64::from(u8::from(s));
                    succ_n += 1.0;
                    task_succ += f64::from(u8::from(s));
                    task_succ_n += 1.0;
                }
                m.insert(format!("return_task{task}_ep{ep}"), ret);
            }
            m.insert(format!("return_task{task}"), task_ret / per as f64);
            if task_succ_n > 0.0 {
                m.insert(format!("success_task{task}"), task_succ / task_succ_n);
            }
        }
        m.insert("eval_return".into(), sum / episodes.len() as f64);
        if succ_n > 0.0 {
            m.insert("success_rate".into(), succ / succ_n);
        }
        Ok(m)
    }
}

/// One held-out evaluation episode as it was played: the env's state vectors (the reset's
/// first, so one more than the actions), the actions and the rewards, unnormalised. Frames are
/// not kept.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeTrace {
    /// The task's index in the run.
    pub task: usize,
    /// The episode's index among the task's evaluation episodes (its held-out seed).
    pub episode: usize,
    /// The undiscounted return.
    #[serde(rename = "return")]
    pub ret: f64,
    /// Env steps taken.
    pub length: usize,
    /// Whether the env reported success; `None` when it never reports it.
    pub success: Option<bool>,
    /// The state vector after the reset and after every step (`length + 1` of them); empty
    /// for a pixel-only env.
    pub states: Vec<Vec<f32>>,
    /// The action of every step.
    pub actions: Vec<Vec<f32>>,
    /// The reward of every step.
    pub rewards: Vec<f64>,
}

impl EpisodeTrace {
    fn new(task: usize, episode: usize) -> Self {
        Self {
            task,
            episode,
            ret: 0.0,
            length: 0,
            success: None,
            states: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
        }
    }

    fn push(&mut self, t: &Transition<'_>) {
        if let Some(s) = &t.obs.state {
            self.states.push(s.clone());
        }
        if !t.first {
            self.actions.push(t.action.to_vec());
            self.rewards.push(t.reward);
        }
    }
}

impl Trainer {
    /// Runs `episodes` evaluation episodes per task with the policy's mode, and DFM on the
    /// first episode of each task (held out: never in the replay): `dfm` as eq:dfm defines it
    /// (the prior on the real `c_t`) and `dfm_imagined` (on `Ψ(h)`, as imagination rolls it).
    pub fn evaluate(&mut self, episodes: usize) -> Result<Metrics> {
        self.evaluate_with(episodes, PolicyMode::Greedy)
    }

    /// [`Trainer::evaluate`] with the actions of `policy`: the mode (`Greedy`, the protocol's
    /// evaluation), the actor's samples (`Explore`, as training collects) or uniform random
    /// actions (`Random`, the floor), on the same held-out episode seeds. Training's random
    /// streams and the actor's state are left as they were.
    pub fn evaluate_with(&mut self, episodes: usize, policy: PolicyMode) -> Result<Metrics> {
        self.set_aside(|t| t.evaluate_inner(episodes, policy, None))
    }

    /// [`Trainer::evaluate_with`], and every episode as it was played, task-major (the same
    /// episodes, seeds and metrics).
    pub fn evaluate_traced(
        &mut self,
        episodes: usize,
        policy: PolicyMode,
    ) -> Result<(Metrics, Vec<EpisodeTrace>)> {
        let mut traces = Vec::with_capacity(episodes * self.envs.len());
        let m = self.set_aside(|t| t.evaluate_inner(episodes, policy, Some(&mut traces)))?;
        Ok((m, traces))
    }

    /// Runs `f` on held-out episodes and puts training's acting state (its random streams,
    /// [`crate::agent::ActingStreams`]) back as it was before, whether `f` succeeded or not.
    fn set_aside<T>(&mut self, f: impl FnOnce(&mut Self) -> Result<T>) -> Result<T> {
        let saved = self.agent.streams()?;
        let out = f(self);
        self.agent.restore_streams(&saved)?;
        out
    }

    fn evaluate_inner(
        &mut self,
        episodes: usize,
        policy: PolicyMode,
        mut traces: Option<&mut Vec<EpisodeTrace>>,
    ) -> Result<Metrics> {
        let tasks = self.envs.len();
        let mut played = Vec::new();
        // eq:dfm's (the prior on the real c_t) and imagination's (on Ψ(h)): (sum, count)
        let (mut dfm, mut imagined) = ((0.0, 0.0), (0.0, 0.0));
        for task in 0..tasks {
            for ep in 0..episodes {
                let mut trace = traces.is_some().then(|| EpisodeTrace::new(task, ep));
                let (held, outcome) =
                    self.held_out_episode(task, task * episodes + ep, policy, trace.as_mut())?;
                played.push(outcome.episode(task));
                if let (Some(all), Some(mut trace)) = (traces.as_deref_mut(), trace) {
                    trace.ret = outcome.ret;
                    trace.length = outcome.length;
                    trace.success = outcome.success;
                    all.push(trace);
                }
                if ep == 0 {
                    let both = [RollGrounding::Real, RollGrounding::Semantic];
                    let h = self.cfg.dfm_horizon;
                    if let Some(d) = self.agent.replay_dfm_with(&held, task, h, &both)? {
                        for (acc, d) in [&mut dfm, &mut imagined].into_iter().zip(&d) {
                            acc.0 += d.dfm;
                            acc.1 += 1.0;
                        }
                    }
                }
            }
        }
        let report = EvalReport {
            episodes_per_task: episodes,
        };
        let mut m = report.evaluate(&played)?;
        for (key, (sum, n)) in [("dfm", dfm), ("dfm_imagined", imagined)] {
            if n > 0.0 {
                m.insert(key.into(), sum / n);
            }
        }
        Ok(m)
    }

    /// Evaluation episode `index` of `task` with `policy`'s actions, held out (never in the
    /// training replay): the episode as a replay of its own, and its outcome; `trace`, when
    /// given, gets every step as played. Random actions, the posterior's samples and the
    /// policy's draw from streams of the episode's own seed, not from training's, so the episode
    /// depends only on the weights and `index`. Call it inside [`Trainer::set_aside`].
    fn held_out_episode(
        &mut self,
        task: usize,
        index: usize,
        policy: PolicyMode,
        mut trace: Option<&mut EpisodeTrace>,
    ) -> Result<(Replay, EpisodeOutcome)> {
        let seed = self.episode_seed(u64::MAX / 2 + index as u64);
        let layout = *self.agent.layout();
        let mut held = Replay::new(
            layout,
            ReplayConfig {
                capacity: 100_000,
                chunk_steps: 4096,
                memory_budget: None,
            },
        )?;
        let mut actions = Noise::new(seed ^ 0x7a6e);
        // the posterior's and the policy's samples from the episode's seed too, so that episode
        // `index` is the same alone as inside an evaluation of many (callers set the streams
        // aside)
        self.agent.seed_streams(seed);
        let env = &mut *self.envs[task];
        let outcome = run_episode(
            env,
            &mut self.agent,
            task,
            seed,
            actions.rng(),
            |agent, t| {
                store(agent, &mut held, task, t)?;
                if let Some(trace) = trace.as_deref_mut() {
                    trace.push(t);
                }
                Ok(policy)
            },
        )?;
        Ok((held, outcome))
    }

    /// Open-loop predictions ([`crate::agent::OpenLoopPrediction`]) on held-out evaluation
    /// episode `episode` of `task`, once per conditioning in `groundings` (the same episode for
    /// each), with the episode's return. Training state is untouched.
    pub fn open_loop(
        &mut self,
        task: usize,
        episode: usize,
        horizon: usize,
        groundings: &[girl_rssm::RollGrounding],
    ) -> Result<(Vec<crate::agent::OpenLoopPrediction>, f64)> {
        let prefix = crate::agent::OPEN_LOOP_PREFIX;
        self.open_loop_from(task, episode, prefix, horizon, groundings)
    }

    /// [`Trainer::open_loop`] after an observed prefix of `prefix` steps (≥ 1) instead of 5:
    /// the roll starts at episode step `prefix` and lasts `min(horizon, length − prefix)`
    /// steps. An error when the episode has fewer than `prefix + 2` steps.
    pub fn open_loop_from(
        &mut self,
        task: usize,
        episode: usize,
        prefix: usize,
        horizon: usize,
        groundings: &[girl_rssm::RollGrounding],
    ) -> Result<(Vec<crate::agent::OpenLoopPrediction>, f64)> {
        if task >= self.envs.len() || horizon == 0 || prefix == 0 {
            return Err(TraitsError::invalid(
                "open_loop",
                format!("task {task} of {}, prefix {prefix}, horizon {horizon}: need a task of the run, a prefix ≥ 1 and a horizon ≥ 1", self.envs.len()),
            )
            .into());
        }
        self.set_aside(|t| {
            let (held, outcome) = t.held_out_episode(task, episode, PolicyMode::Greedy, None)?;
            let preds = t
                .agent
                .replay_open_loop_from(&held, task, prefix, horizon, groundings)?
                .ok_or_else(|| {
                    TraitsError::invalid(
                        "open_loop",
                        format!(
                            "the episode has {} steps, fewer than the prefix {prefix} + 2",
                            held.len()
                        ),
                    )
                })?;
            Ok((preds, outcome.ret))
        })
    }

    /// DFM on `episodes` held-out episodes per task, at every horizon in `horizons` (each
    /// capped by the episode's length after the 5-step prefix): `DFM(L)` averaged over
    /// episodes and tasks, by L. The per-step KLs of one open-loop roll to the longest horizon
    /// give every shorter `DFM(L)` (eq:dfm is a running mean). Training state is untouched.
    pub fn dfm_curve(
        &mut self,
        horizons: &[usize],
        episodes: usize,
    ) -> Result<BTreeMap<usize, f64>> {
        let longest = horizons.iter().copied().max().unwrap_or(0);
        if longest == 0 || episodes == 0 {
            return Err(TraitsError::invalid(
                "dfm_curve",
                "needs a horizon ≥ 1 and at least one episode",
            )
            .into());
        }
        self.set_aside(|t| {
            let mut sums: BTreeMap<usize, (f64, f64)> = BTreeMap::new();
            for task in 0..t.envs.len() {
                for ep in 0..episodes {
                    let (held, _) =
                        t.held_out_episode(task, task * episodes + ep, PolicyMode::Greedy, None)?;
                    let Some(d) = t.agent.replay_dfm(&held, task, longest)? else {
                        continue;
                    };
                    for &l in horizons {
                        let l = l.min(d.per_step.len());
                        if l == 0 {
                            continue;
                        }
                        let v = d.per_step[..l].iter().sum::<f64>() / l as f64;
                        let e = sums.entry(l).or_insert((0.0, 0.0));
                        e.0 += v;
                        e.1 += 1.0;
                    }
                }
            }
            Ok(sums.into_iter().map(|(l, (s, n))| (l, s / n)).collect())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ep(ret: f64, success: Option<bool>) -> Episode {
        Episode {
            ret,
            length: 10,
            success,
            task: None,
        }
    }

    /// Means per task and overall, success over the episodes that report it, and the errors.
    #[test]
    fn the_report_averages_per_task_and_overall() {
        let eps = [
            ep(1.0, Some(true)),
            ep(3.0, Some(false)),
            ep(5.0, None),
            ep(7.0, Some(true)),
        ];
        let m = EvalReport {
            episodes_per_task: 2,
        }
        .evaluate(&eps)
        .unwrap();
        assert_eq!(m["return_task0"], 2.0);
        assert_eq!(m["return_task1"], 6.0);
        assert_eq!(m["return_task1_ep0"], 5.0);
        assert_eq!(m["eval_return"], 4.0);
        assert_eq!(m["success_task0"], 0.5);
        assert_eq!(m["success_task1"], 1.0);
        assert!((m["success_rate"] - 2.0 / 3.0).abs() < 1e-12);
        let three = EvalReport {
            episodes_per_task: 3,
        };
        assert!(three.evaluate(&eps).is_err());
        let nan = [ep(f64::NAN, None), ep(1.0, None), ep(1.0, None)];
        assert!(three.evaluate(&nan).is_err());
    }
}
