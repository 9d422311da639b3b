//! Observation and action spaces (gymnasium's `Box`, and pixel frames).

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// A box `[low, high]` in `R^n` (gymnasium's `Box` with a one-dimensional shape, `float32`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BoxSpace {
    low: Vec<f32>,
    high: Vec<f32>,
}

impl BoxSpace {
    /// A box from per-dimension bounds; `low ≤ high` elementwise, no NaN.
    pub fn new(low: Vec<f32>, high: Vec<f32>) -> Result<Self> {
        if low.len() != high.len() {
            return Err(Error::shape("BoxSpace high", low.len(), high.len()));
        }
        if low.is_empty() {
            return Err(Error::invalid(
                "BoxSpace",
                "must have at least one dimension",
            ));
        }
        for (i, (l, h)) in low.iter().zip(&high).enumerate() {
            if l.is_nan() || h.is_nan() || l > h {
                return Err(Error::invalid(
                    "BoxSpace",
                    format!("dimension {i}: low {l} > high {h} or NaN"),
                ));
            }
        }
        Ok(Self { low, high })
    }

    /// The box `[lo, hi]^n`.
    pub fn uniform(n: usize, lo: f32, hi: f32) -> Result<Self> {
        Self::new(vec![lo; n], vec![hi; n])
    }

    /// The dimension `n`.
    pub fn dim(&self) -> usize {
        self.low.len()
    }

    /// Lower bounds.
    pub fn low(&self) -> &[f32] {
        &self.low
    }

    /// Upper bounds.
    pub fn high(&self) -> &[f32] {
        &self.high
    }

    /// Whether `x` has the right length and lies in the box.
    pub fn contains(&self, x: &[f32]) -> bool {
        x.len() == self.dim()
            && x.iter()
                .zip(&self.low)
                .zip(&self.high)
                .all(|((v, l), h)| v >= l && v <= h)
    }

    /// Checks length and finiteness of an action and returns it clipped into the box.
    ///
    /// This is the action contract of every GIRL environment: a wrong length or a NaN is an
    /// error, a finite value outside the bounds is clipped (as dm_control does).
    pub fn clip_action(&self, env: &str, action: &[f32]) -> Result<Vec<f32>> {
        if action.len() != self.dim() {
            return Err(Error::shape(
                format!("action for {env}"),
                [self.dim()],
                [action.len()],
            ));
        }
        if let Some(bad) = action.iter().find(|a| !a.is_finite()) {
            return Err(Error::NonFinite {
                what: format!("action for {env}"),
                value: f64::from(*bad),
            });
        }
        Ok(action
            .iter()
            .zip(&self.low)
            .zip(&self.high)
            .map(|((a, l), h)| a.clamp(*l, *h))
            .collect())
    }

    /// A uniform draw from the box (dimensions with an infinite bound draw from N(0, 1)).
    pub fn sample(&self, rng: &mut impl Rng) -> Vec<f32> {
        self.low
            .iter()
            .zip(&self.high)
            .map(|(l, h)| {
                if l.is_finite() && h.is_finite() {
                    l + (h - l) * rng.random::<f32>()
                } else {
                    rng.sample::<f32, _>(rand_distr::StandardNormal)
                        .clamp(*l, *h)
                }
            })
            .collect()
    }
}

/// An RGB or grey frame `height × width × channels`, `u8`, row 0 at the top.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct PixelSpace {
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// Channels (3 for RGB, 1 for grey).
    pub channels: usize,
}

impl PixelSpace {
    /// Bytes in one frame.
    pub fn len(&self) -> usize {
        self.height * self.width * self.channels
    }

    /// Whether a frame has no pixels.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// What an environment observes: a state vector, pixels, or both.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObservationSpace {
    /// The state vector's box, when the env gives states.
    pub state: Option<BoxSpace>,
    /// The frame's shape, when the env gives pixels.
    pub pixels: Option<PixelSpace>,
}
