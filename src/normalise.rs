//! The state-observation normaliser: per-dimension mean and standard deviation fitted on the
//! replay when learning starts (the prefill data), then fixed for the run.
//!
//! Proprioceptive states come in their physical units (metres, radians); many are a few
//! centimetres wide. Under the world model's unit-variance Gaussian decoder such a dimension is
//! worth almost nothing to reconstruct, so the posterior learns to ignore it and the reward
//! head, which reads the latent, cannot see it. Normalising to unit scale makes every
//! dimension count. The world model, the grounder and the policy all see normalised states;
//! the replay keeps raw ones.

use serde::{Deserialize, Serialize};

use crate::replay::Replay;

/// Per-dimension affine normaliser `x ↦ clip((x − mean) / std, ±CLIP)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StateNorm {
    /// Per-dimension mean.
    pub mean: Vec<f32>,
    /// Per-dimension standard deviation, at least [`StateNorm::MIN_STD`].
    pub std: Vec<f32>,
}

impl StateNorm {
    /// Floor of every standard deviation (a dimension constant in the prefill data is
    /// centred, not blown up).
    pub const MIN_STD: f32 = 1e-2;
    /// Normalised values are clipped to ±CLIP.
    pub const CLIP: f32 = 10.0;

    /// Fits mean and std over every stored state of the replays; `None` when they hold no
    /// states (pixel-only layouts) or no steps.
    pub fn fit(replays: &[&Replay]) -> Option<Self> {
        let mut acc: Option<(Vec<f64>, Vec<f64>, u64)> = None;
        for r in replays {
            let (s, s2, n) = r.state_sums();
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
                ((x2 / n - m * m).max(0.0).sqrt() as f32).max(Self::MIN_STD)
            })
            .collect();
        Some(Self { mean, std })
    }

    /// The state dimension.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Normalises rows of `dim()` values in place (a batch's `[B, T, d]` or one observation).
    pub fn apply(&self, x: &mut [f32]) {
        let d = self.dim();
        if d == 0 {
            return;
        }
        for row in x.chunks_exact_mut(d) {
            for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *v = ((*v - m) / s).clamp(-Self::CLIP, Self::CLIP);
            }
        }
    }
}
