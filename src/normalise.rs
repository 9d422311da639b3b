//! The state-observation normaliser: per-dimension mean and standard deviation fitted on the
//! replay when learning starts (the prefill data), then fixed for the run.
//!
//! Proprioceptive states come in their physical units (metres, radians); many are a few
//! centimetres wide. Under the world model's unit-variance Gaussian decoder such a dimension is
//! worth almost nothing to reconstruct, so the posterior learns to ignore it and the reward
//! head, which reads the latent, cannot see it. Normalising to unit scale makes every
//! dimension count. The world model, the grounder and the policy all see normalised states;
//! the replay keeps raw ones.
//!
//! A dimension the prefill does not scale is fitted again. A quantity drawn at reset and then
//! held (finger-turn_hard's target position) is constant over a one-episode prefill: its std
//! would sit at the floor and every later episode's value be multiplied by 1/[`StateNorm::MIN_STD`]
//! and clipped to ±[`StateNorm::CLIP`], the input the task turns on saturated. So at every episode
//! end ([`StateNorm::refit_from`]) a dimension whose spread over the stored episode starts, the
//! environment's reset distribution that no policy moves, is wider than its fitted std, or whose
//! prefill spread was below the floor, joins [`StateNorm::refit`], and the listed dimensions are
//! fitted again on the whole replay.
//!
//! A dimension the policy drives past the clip is fitted again too. The prefill's random actions
//! barely move some states that a learned policy drives far (a running cheetah's forward speed,
//! fitted to a std of 0.33 m/s, is past the clip at 3.2 m/s on 84% of the replay's states at
//! 3.2·10⁵ env steps; a swung-up cart-pole's `cos` of the pole angle, fitted hanging down, is
//! past it before the pole is horizontal). Past the clip the world model cannot tell values apart, and the
//! reward these tasks pay turns on exactly those states. So a dimension past the clip on more
//! than [`StateNorm::SATURATED`] of a finished episode's states joins [`StateNorm::refit`] as
//! well ([`StateNorm::saturated`]) under [`StateTail::Refit`]. A dimension the policy keeps
//! within the clip stays as the prefill fixed it.
//!
//! Refitting a dimension the policy drives makes its scale follow the policy: on
//! cartpole-swingup a policy that spins the pole widens the angular velocity's std from 1.1 to
//! 14 rad/s, and the slow velocities that balancing turns on shrink to a few hundredths. The
//! default, [`StateTail::Squash`], keeps the prefill's scale and lets values past the clip go on
//! logarithmically instead (`±(CLIP + ln(1 + |z| − CLIP))`: continuous, slope 1 at the clip,
//! increasing), so no value is lost and the map never changes; within the clip it is the
//! identity, so a run that never reaches the clip is the same under every tail.

use serde::{Deserialize, Serialize};

use crate::replay::{Replay, StateSums};

/// What the normaliser does with a value past ±[`StateNorm::CLIP`] fitted stds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StateTail {
    /// Clipped to ±CLIP: every value past it reads the same (the rule before 2026-12-25, and
    /// what a configuration written before the choice reads as).
    #[default]
    Clip,
    /// Clipped, and a dimension past the clip on more than [`StateNorm::SATURATED`] of a
    /// finished episode's states is fitted again on the whole replay (its scale then follows
    /// the policy's states).
    Refit,
    /// `±(CLIP + ln(1 + |z| − CLIP))` past the clip: increasing, slope 1 at the clip, the
    /// prefill's scale kept (the default of new runs).
    Squash,
}

impl StateTail {
    /// `z` (a normalised value) under this tail.
    pub fn map(self, z: f32) -> f32 {
        let c = StateNorm::CLIP;
        match self {
            Self::Clip | Self::Refit => z.clamp(-c, c),
            Self::Squash if z.abs() <= c => z,
            Self::Squash => z.signum() * (c + (z.abs() - c).ln_1p()),
        }
    }
}

/// Per-dimension affine normaliser `x ↦ tail((x − mean) / std)`, the tail a clip to ±CLIP or a
/// logarithm past it ([`StateTail`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StateNorm {
    /// Per-dimension mean.
    pub mean: Vec<f32>,
    /// Per-dimension standard deviation, at least [`StateNorm::MIN_STD`].
    pub std: Vec<f32>,
    /// The dimensions the prefill did not scale, ascending: spread below [`StateNorm::MIN_STD`]
    /// in the data of the first fit, over the episode starts wider than the fitted std, or
    /// (under [`StateTail::Refit`]) past the clip on more than [`StateNorm::SATURATED`] of an
    /// episode's states. [`StateNorm::refit_from`] fits them again (empty in a checkpoint
    /// written before this field).
    #[serde(default)]
    pub refit: Vec<usize>,
}

impl StateNorm {
    /// Floor of every standard deviation (a dimension constant in the prefill data is
    /// centred, not blown up).
    pub const MIN_STD: f32 = 1e-2;
    /// Normalised values past ±CLIP are clipped, or squashed ([`StateTail`]).
    pub const CLIP: f32 = 10.0;
    /// The share of an episode's states past the clip above which a dimension is fitted again.
    pub const SATURATED: f64 = 0.01;

    /// Fits mean and std over every stored state of the replays; `None` when they hold no
    /// states (pixel-only layouts) or no steps.
    pub fn fit(replays: &[&Replay]) -> Option<Self> {
        let (mean, spread) = Self::moments(replays)?;
        let refit = spread
            .iter()
            .enumerate()
            .filter(|(_, &s)| s < Self::MIN_STD)
            .map(|(i, _)| i)
            .collect();
        let std = spread.iter().map(|s| s.max(Self::MIN_STD)).collect();
        Some(Self { mean, std, refit })
    }

    /// The dimensions past the clip (before it is applied) on more than
    /// [`StateNorm::SATURATED`] of `rows` (raw states, `dim()` values each), ascending; none
    /// when `rows` is empty or not a whole number of states.
    pub fn saturated(&self, rows: &[f32]) -> Vec<usize> {
        let d = self.dim();
        if d == 0 || rows.is_empty() || rows.len() % d != 0 {
            return Vec::new();
        }
        let mut past = vec![0usize; d];
        for row in rows.chunks_exact(d) {
            for (i, (&x, n)) in row.iter().zip(past.iter_mut()).enumerate() {
                if ((x - self.mean[i]) / self.std[i]).abs() > Self::CLIP {
                    *n += 1;
                }
            }
        }
        let count = (rows.len() / d) as f64;
        past.iter()
            .enumerate()
            .filter(|(_, &n)| n as f64 > Self::SATURATED * count)
            .map(|(i, _)| i)
            .collect()
    }

    /// At an episode end: lists the dimensions whose spread over the episode starts in
    /// `replays` is wider than their fitted std, and those past the clip on more than
    /// [`StateNorm::SATURATED`] of `episode` (the finished episode's raw states, `dim()` values
    /// each; empty to skip that test), then fits every listed dimension of
    /// [`StateNorm::refit`] again on every state `replays` hold (the floor kept), the others
    /// unchanged. Returns whether anything was fitted: false when no dimension is listed, the
    /// replays hold no states, or their dimension is not this one's.
    pub fn refit_from(&mut self, replays: &[&Replay], episode: &[f32]) -> bool {
        let d = self.dim();
        let mut listed = self.saturated(episode);
        if let Some((_, starts)) = Self::moments_of(replays, Replay::start_state_sums) {
            if starts.len() == d {
                listed.extend((0..d).filter(|&i| starts[i] > self.std[i]));
            }
        }
        for i in listed {
            if !self.refit.contains(&i) {
                self.refit.push(i);
            }
        }
        self.refit.sort_unstable();
        if self.refit.is_empty() {
            return false;
        }
        let Some((mean, spread)) = Self::moments(replays).filter(|(m, _)| m.len() == d) else {
            return false;
        };
        for &i in &self.refit {
            self.mean[i] = mean[i];
            self.std[i] = spread[i].max(Self::MIN_STD);
        }
        true
    }

    /// Per-dimension mean and standard deviation (no floor) over every stored state.
    fn moments(replays: &[&Replay]) -> Option<(Vec<f32>, Vec<f32>)> {
        Self::moments_of(replays, Replay::state_sums)
    }

    /// Per-dimension mean and standard deviation (no floor) from the replays' `sums`.
    fn moments_of(
        replays: &[&Replay],
        sums: fn(&Replay) -> StateSums,
    ) -> Option<(Vec<f32>, Vec<f32>)> {
        let mut acc: Option<StateSums> = None;
        for r in replays {
            let (s, s2, n) = sums(r);
            match &mut acc {
                None => acc = Some((s, s2, n)),
                Some((a, a2, an)) => {
                    for (x, y) in a.iter_mut().zip(&s) {
                        *x += y;
                    }
                    for (x, y) in a2.iter_mut().zip(&s2) {
                        *x += y;
                    }
                    *an += n;
                }
            }
        }
        let (s, s2, n) = acc?;
        if n == 0 || s.is_empty() {
            return None;
        }
        let n = n as f64;
        let mean: Vec<f32> = s.iter().map(|x| (x / n) as f32).collect();
        let std = s
            .iter()
            .zip(&s2)
            .map(|(x, x2)| {
                let m = x / n;
                (x2 / n - m * m).max(0.0).sqrt() as f32
            })
            .collect();
        Some((mean, std))
    }

    /// The state dimension.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Normalises rows of `dim()` values in place (a batch's `[B, T, d]` or one observation),
    /// values past the clip under `tail`.
    pub fn apply(&self, x: &mut [f32], tail: StateTail) {
        let d = self.dim();
        if d == 0 {
            return;
        }
        for row in x.chunks_exact_mut(d) {
            for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *v = tail.map((*v - m) / s);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::{ReplayConfig, StepLayout, StepRecord};

    /// `episodes` episodes of `len` steps of a 2-d state `state(e, t)`.
    fn replay_of(episodes: usize, len: usize, state: impl Fn(usize, usize) -> [f32; 2]) -> Replay {
        let layout = StepLayout {
            state_dim: 2,
            pixels: None,
            action_dim: 1,
            feature_dim: 0,
        };
        let cfg = ReplayConfig {
            capacity: 10_000,
            chunk_steps: 256,
            memory_budget: None,
        };
        let mut r = Replay::new(layout, cfg).unwrap();
        for e in 0..episodes {
            for t in 0..len {
                let s = state(e, t);
                r.push(&StepRecord {
                    state: Some(&s),
                    pixels: None,
                    action: &[0.0],
                    reward: 0.0,
                    is_first: t == 0,
                    is_terminal: false,
                    task: 0,
                    features: None,
                })
                .unwrap();
            }
        }
        r
    }

    /// Dimension 0 moves within an episode from the same start; dimension 1 is the episode's
    /// goal `GOALS[e]`, drawn at reset and held.
    const GOALS: [f32; 4] = [0.3, -0.2, 0.1, -0.4];

    fn goal_task(episodes: usize) -> Replay {
        replay_of(episodes, 100, |e, t| [(t as f32 * 0.7).sin(), GOALS[e]])
    }

    #[test]
    fn a_goal_held_through_the_prefill_is_fitted_again_from_the_replay() {
        // a one-episode prefill: the goal is constant, so its std sits at the floor
        let mut norm = StateNorm::fit(&[&goal_task(1)]).unwrap();
        assert_eq!(norm.refit, vec![1]);
        assert_eq!(norm.std[1], StateNorm::MIN_STD);
        let moving = (norm.mean[0], norm.std[0]);
        // without the refit a later goal of −0.2 is saturated at the clip
        let mut x = [0.0, -0.2];
        norm.apply(&mut x, StateTail::Clip);
        assert_eq!(x[1], -StateNorm::CLIP);
        // four episodes with four goals: the goal's scale comes from them
        assert!(norm.refit_from(&[&goal_task(4)], &[]));
        let m = GOALS.iter().sum::<f32>() / 4.0;
        let sd = (GOALS.iter().map(|g| (g - m) * (g - m)).sum::<f32>() / 4.0).sqrt();
        assert!((norm.mean[1] - m).abs() < 1e-5, "{} vs {m}", norm.mean[1]);
        assert!((norm.std[1] - sd).abs() < 1e-5, "{} vs {sd}", norm.std[1]);
        let mut x = [0.0, -0.2];
        norm.apply(&mut x, StateTail::Clip);
        assert!(x[1].abs() < 2.0, "{}", x[1]);
        // the dimension the prefill scaled stays as the prefill fixed it
        assert_eq!((norm.mean[0], norm.std[0]), moving);
        assert_eq!(norm.refit, vec![1]);
    }

    #[test]
    fn a_dimension_whose_episode_starts_spread_wider_than_the_prefill_joins_the_refit() {
        // the prefill moves dimension 1 a little about its start; the starts, one per
        // episode, spread wider (finger-turn_hard's distance to the target)
        let state = |e: usize, t: usize| [(t as f32).sin(), GOALS[e] + 0.02 * (t as f32).cos()];
        let mut norm = StateNorm::fit(&[&replay_of(1, 100, state)]).unwrap();
        assert!(norm.refit.is_empty(), "{:?}", norm.std);
        assert!(
            norm.std[1] > StateNorm::MIN_STD && norm.std[1] < 0.02,
            "{}",
            norm.std[1]
        );
        assert!(norm.refit_from(&[&replay_of(4, 100, state)], &[]));
        assert_eq!(norm.refit, vec![1]);
        assert!(norm.std[1] > 0.2, "{}", norm.std[1]);
    }

    /// The last episode's states of `r`, raw, `len` rows of 2 (the same as a window's).
    fn last_episode(r: &Replay, len: usize) -> Vec<f32> {
        let states = r.recent_states(len);
        assert_eq!(states, r.window(r.len() - len, len).unwrap().states);
        states
    }

    #[test]
    fn a_policy_that_drives_a_state_further_within_the_clip_refits_nothing() {
        // every episode starts at rest; later episodes move dimension 0 five times further
        // than the prefill (std 0.71): at most 7 std, inside the clip
        let prefill = replay_of(1, 100, |_, t| [(t as f32 * 0.3).sin(), (t as f32).cos()]);
        let mut norm = StateNorm::fit(&[&prefill]).unwrap();
        assert!(norm.refit.is_empty());
        let before = norm.clone();
        let later = replay_of(4, 100, |e, t| {
            let reach = if e == 0 { 1.0 } else { 5.0 };
            [reach * (t as f32 * 0.3).sin(), (t as f32).cos()]
        });
        assert!(norm.saturated(&last_episode(&later, 100)).is_empty());
        assert!(!norm.refit_from(&[&later], &last_episode(&later, 100)));
        assert_eq!(norm, before);
    }

    #[test]
    fn a_state_the_policy_drives_past_the_clip_is_fitted_again() {
        // later episodes move dimension 0 to 14 prefill stds (a running cheetah's speed): past
        // the clip on about half their steps, so the world model would see it saturated
        let prefill = replay_of(1, 100, |_, t| [(t as f32 * 0.3).sin(), (t as f32).cos()]);
        let mut norm = StateNorm::fit(&[&prefill]).unwrap();
        let held = (norm.mean[1], norm.std[1]);
        let later = replay_of(4, 100, |e, t| {
            let reach = if e == 0 { 1.0 } else { 10.0 };
            [reach * (t as f32 * 0.3).sin(), (t as f32).cos()]
        });
        let episode = last_episode(&later, 100);
        let mut x = [10.0, 0.0];
        norm.apply(&mut x, StateTail::Clip);
        assert_eq!(x[0], StateNorm::CLIP, "saturated before the refit");
        assert_eq!(norm.saturated(&episode), vec![0]);
        // without the episode's states only the starts are tested: nothing is listed
        assert!(!norm.clone().refit_from(&[&later], &[]));
        assert!(norm.refit_from(&[&later], &episode));
        assert_eq!(norm.refit, vec![0]);
        let mut x = [10.0, 0.0];
        norm.apply(&mut x, StateTail::Clip);
        assert!(x[0] < 2.5, "{}", x[0]);
        // the dimension within the clip stays as the prefill fixed it
        assert_eq!((norm.mean[1], norm.std[1]), held);
        // a short or ragged slice tests nothing
        assert!(norm.saturated(&episode[..3]).is_empty());
        // one state past the clip in a hundred is not saturation; two are
        let mut few = vec![0.0f32; 200];
        few[0] = 1e3;
        assert!(norm.saturated(&few).is_empty());
        few[2] = 1e3;
        assert_eq!(norm.saturated(&few), vec![0]);
    }

    #[test]
    fn the_squashed_tail_keeps_every_value_and_the_clip_range_as_it_was() {
        let c = StateNorm::CLIP;
        let squash = |z: f32| StateTail::Squash.map(z);
        // within the clip the identity, so a run that never reaches it is the same
        for z in [-c, -3.5, 0.0, 0.25, 9.99, c] {
            assert_eq!(squash(z), z);
            assert_eq!(StateTail::Clip.map(z), z);
        }
        // past it: increasing, odd, continuous with slope 1 at the clip, logarithmic
        let zs: Vec<f32> = (0..400).map(|i| c + i as f32 * 0.5).collect();
        assert!(zs.windows(2).all(|w| squash(w[1]) > squash(w[0])));
        assert_eq!(squash(-25.0), -squash(25.0));
        let h = 1e-3;
        assert!(((squash(c + h) - squash(c)) / h - 1.0).abs() < 1e-2);
        assert!((squash(c + (std::f32::consts::E - 1.0)) - (c + 1.0)).abs() < 1e-5);
        assert!(squash(1e6) < 25.0);
        // the clip reads every such value the same
        assert_eq!(StateTail::Clip.map(25.0), StateTail::Clip.map(1e6));
        assert_eq!(StateTail::Refit.map(-25.0), -c);
        // on the normaliser: the squash keeps what the clip loses
        let norm = StateNorm {
            mean: vec![0.0],
            std: vec![0.1],
            refit: Vec::new(),
        };
        let (mut a, mut b) = ([2.0f32, 3.0], [2.0f32, 3.0]);
        norm.apply(&mut a, StateTail::Clip);
        norm.apply(&mut b, StateTail::Squash);
        assert_eq!(a, [c, c]);
        assert!(b[1] > b[0] && b[0] > c, "{b:?}");
        // a tail's name in a configuration
        assert_eq!(
            serde_json::to_string(&StateTail::Squash).unwrap(),
            "\"squash\""
        );
        assert_eq!(StateTail::default(), StateTail::Clip);
    }

    #[test]
    fn a_checkpoint_without_the_refit_list_still_loads() {
        let old = r#"{"mean":[0.0,1.0],"std":[1.0,0.01]}"#;
        let norm: StateNorm = serde_json::from_str(old).unwrap();
        assert!(norm.refit.is_empty());
    }

    #[test]
    fn a_replay_of_another_dimension_refits_nothing() {
        let mut norm = StateNorm {
            mean: vec![0.0; 3],
            std: vec![1.0, 1.0, StateNorm::MIN_STD],
            refit: vec![2],
        };
        let before = norm.clone();
        assert!(!norm.refit_from(&[&goal_task(2)], &[0.0; 9]));
        assert_eq!(norm, before);
    }
}
