//! λ-returns (Dreamer's TD(λ) targets) and the percentile return normaliser of DreamerV3.

use candle_core::Tensor;
use girl_traits::{ensure_finite, Error as TraitsError};
use serde::{Deserialize, Serialize};

use crate::Result;

/// λ-returns over an imagined trajectory of states `s_0 … s_H`.
///
/// `rewards[t]` and `continues[t]` (`[H, N]`) belong to the arrival in `s_{t+1}`; `values`
/// (`[H+1, N]`) are `v(s_0) … v(s_H)`. With `R_H = v(s_H)`:
/// `R_t = r_{t+1} + γ c_{t+1} ((1 − λ) v(s_{t+1}) + λ R_{t+1})`, returned as `[H, N]` for
/// `t = 0 … H−1`. Differentiable in all inputs (the actor's loss back-propagates through it).
pub fn lambda_returns(
    rewards: &Tensor,
    continues: &Tensor,
    values: &Tensor,
    gamma: f64,
    lambda: f64,
) -> Result<Tensor> {
    let h = rewards.dim(0)?;
    if continues.dims() != rewards.dims()
        || values.dim(0)? != h + 1
        || values.dims()[1..] != rewards.dims()[1..]
    {
        return Err(TraitsError::shape(
            "lambda_returns inputs (rewards, continues [H, N], values [H+1, N])",
            (rewards.dims(), [h + 1]),
            (continues.dims(), values.dims()),
        )
        .into());
    }
    let mut next = values.get(h)?;
    let mut out = Vec::with_capacity(h);
    for t in (0..h).rev() {
        let v_next = values.get(t + 1)?;
        let blend = ((&v_next * (1.0 - lambda))? + (&next * lambda)?)?;
        let ret = (rewards.get(t)? + (continues.get(t)? * gamma)?.mul(&blend)?)?;
        out.push(ret.clone());
        next = ret;
    }
    out.reverse();
    Ok(Tensor::stack(&out, 0)?)
}

/// DreamerV3's return normaliser: `S = max(1, P95(R) − P5(R))` with exponential moving averages
/// of the two percentiles; the actor divides its advantages by `S`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReturnNorm {
    decay: f64,
    low: Option<f64>,
    high: Option<f64>,
}

impl ReturnNorm {
    /// A normaliser with EMA decay `decay` (0.99 in DreamerV3).
    pub fn new(decay: f64) -> Self {
        Self {
            decay,
            low: None,
            high: None,
        }
    }

    /// Updates the percentile averages from a batch of returns and gives the current scale.
    pub fn update(&mut self, returns: &Tensor) -> Result<f64> {
        let mut v = returns
            .detach()
            .flatten_all()?
            .to_dtype(candle_core::DType::F64)?
            .to_vec1::<f64>()?;
        if v.is_empty() {
            return Err(TraitsError::invalid("returns", "empty batch").into());
        }
        for x in &v {
            ensure_finite("λ-return", *x)?;
        }
        v.sort_by(f64::total_cmp);
        let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        let (lo, hi) = (q(0.05), q(0.95));
        let ema = |old: Option<f64>, new: f64| {
            old.map_or(new, |o| self.decay * o + (1.0 - self.decay) * new)
        };
        self.low = Some(ema(self.low, lo));
        self.high = Some(ema(self.high, hi));
        Ok(self.scale())
    }

    /// The current scale `max(1, P95 − P5)`.
    pub fn scale(&self) -> f64 {
        match (self.low, self.high) {
            (Some(l), Some(h)) => (h - l).max(1.0),
            _ => 1.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn lambda_returns_match_a_scalar_loop() {
        let dev = Device::Cpu;
        let r = [1.0, -0.5, 2.0];
        let c = [1.0, 0.0, 1.0];
        let v = [0.3, 0.7, -0.2, 1.5];
        let (g, l) = (0.9, 0.8);
        let got = lambda_returns(
            &Tensor::new(&r, &dev).unwrap().unsqueeze(1).unwrap(),
            &Tensor::new(&c, &dev).unwrap().unsqueeze(1).unwrap(),
            &Tensor::new(&v, &dev).unwrap().unsqueeze(1).unwrap(),
            g,
            l,
        )
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f64>()
        .unwrap();
        let mut next = v[3];
        let mut want = [0.0; 3];
        for t in (0..3).rev() {
            want[t] = r[t] + g * c[t] * ((1.0 - l) * v[t + 1] + l * next);
            next = want[t];
        }
        for (a, b) in got.iter().zip(want) {
            assert!((a - b).abs() < 1e-12, "{got:?} vs {want:?}");
        }
        // λ = 0 is one-step TD, λ = 1 the discounted Monte Carlo return bootstrapped at s_H
        assert!(lambda_returns(
            &Tensor::new(&[[1.0f64]], &dev).unwrap(),
            &Tensor::new(&[[1.0f64]], &dev).unwrap(),
            &Tensor::new(&[[0.0f64], [0.0]], &dev)
                .unwrap()
                .squeeze(1)
                .unwrap(),
            0.9,
            0.5
        )
        .is_err());
    }

    #[test]
    fn return_scale_is_at_least_one_and_tracks_the_spread() {
        let dev = Device::Cpu;
        let mut n = ReturnNorm::new(0.0);
        let small = Tensor::new(&[0.0f64, 0.1, 0.2], &dev).unwrap();
        assert_eq!(n.update(&small).unwrap(), 1.0);
        let wide: Vec<f64> = (0..=100).map(|i| i as f64).collect();
        let s = n
            .update(&Tensor::new(wide.as_slice(), &dev).unwrap())
            .unwrap();
        assert!((s - 90.0).abs() < 1e-9, "{s}");
        assert!(n.update(&Tensor::new(&[f64::NAN], &dev).unwrap()).is_err());
    }
}
