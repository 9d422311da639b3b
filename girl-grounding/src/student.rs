//! The distillation student Φ̂_ζ of sec:distill / sec:details: a ResNet-style CNN with four
//! residual stages of 16/32/64/128 channels, global average pooling, and a linear head to
//! `R^{d_g}`.
//!
//! Each stage halves the resolution: its first unit is `conv3×3/2 → ReLU → conv3×3` with a
//! `conv1×1/2` shortcut, the rest `conv3×3 → ReLU → conv3×3` with the identity, each followed
//! by ReLU; the last convolution of every branch starts at zero (so each unit starts as its
//! shortcut). With three units per stage this is 1.11 M parameters — the paper's "≈ 1.2 M"; a
//! literal one unit per stage would be 0.32 M (`units_per_stage = 1`). No batch statistics:
//! the output is a pure function of the input.

use candle_core::{DType, Device, Tensor, Var};
use girl_traits::Noise;
use serde::{Deserialize, Serialize};

use crate::dinov2::{IMAGENET_MEAN, IMAGENET_STD};
use crate::nn::{linear, param_count, Conv2d, Linear};
use crate::{GroundingError, Result};

/// The student's shape.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct StudentConfig {
    /// Channels of the residual stages.
    pub channels: Vec<usize>,
    /// Residual units per stage.
    pub units_per_stage: usize,
    /// Input channels (3).
    pub in_channels: usize,
    /// Output dimension (d_g).
    pub d_g: usize,
    /// Seed of the initialisation.
    pub seed: u64,
}

impl Default for StudentConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl StudentConfig {
    /// The paper's student (16/32/64/128, three units per stage, d_g 128: 1.11 M parameters).
    pub fn paper() -> Self {
        Self {
            channels: vec![16, 32, 64, 128],
            units_per_stage: 3,
            in_channels: 3,
            d_g: 128,
            seed: 0,
        }
    }

    /// A small CPU preset (one unit per stage).
    pub fn small() -> Self {
        Self {
            units_per_stage: 1,
            ..Self::paper()
        }
    }

    /// Rejects nonsense.
    pub fn validate(&self) -> Result<()> {
        if self.channels.is_empty()
            || self.channels.contains(&0)
            || self.units_per_stage == 0
            || self.in_channels == 0
            || self.d_g == 0
        {
            return Err(GroundingError::invalid(
                "StudentConfig",
                "channels, units, in_channels and d_g must be positive",
            ));
        }
        Ok(())
    }
}

struct Unit {
    conv1: Conv2d,
    conv2: Conv2d,
    shortcut: Option<Conv2d>,
}

/// The student CNN: frames `[N, C, H, W]` in `[0, 1]` → `[N, d_g]`.
pub struct StudentCnn {
    units: Vec<Unit>,
    head: Linear,
    in_channels: usize,
}

impl std::fmt::Debug for StudentCnn {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StudentCnn")
            .field("params", &self.param_count())
            .finish_non_exhaustive()
    }
}

impl StudentCnn {
    /// A freshly initialised student.
    pub fn new(cfg: &StudentConfig, device: &Device) -> Result<Self> {
        cfg.validate()?;
        let mut noise = Noise::new(cfg.seed);
        let mut units = Vec::new();
        let mut c_in = cfg.in_channels;
        for &c in &cfg.channels {
            for u in 0..cfg.units_per_stage {
                let first = u == 0;
                let stride = if first { 2 } else { 1 };
                units.push(Unit {
                    conv1: Conv2d::new(
                        &mut noise,
                        if first { c_in } else { c },
                        c,
                        3,
                        stride,
                        1,
                        device,
                    )?,
                    conv2: Conv2d::new(&mut noise, c, c, 3, 1, 1, device)?.zeroed()?,
                    shortcut: if first {
                        Some(Conv2d::new(&mut noise, c_in, c, 1, 2, 0, device)?)
                    } else {
                        None
                    },
                });
            }
            c_in = c;
        }
        Ok(Self {
            units,
            head: linear(&mut noise, c_in, cfg.d_g, device)?,
            in_channels: cfg.in_channels,
        })
    }

    /// `Φ̂_ζ(o)`, `[N, d_g]`.
    pub fn forward(&self, pixels: &Tensor) -> Result<Tensor> {
        let (_, c, h, w) = pixels.dims4().map_err(|_| {
            girl_traits::Error::shape("student pixels", "[N, C, H, W]", pixels.dims())
        })?;
        if c != self.in_channels || h < 2 || w < 2 {
            return Err(girl_traits::Error::shape(
                "student pixels",
                format!("[N, {}, H ≥ 2, W ≥ 2]", self.in_channels),
                pixels.dims(),
            )
            .into());
        }
        let mut x = pixels.to_dtype(DType::F32)?;
        if c == 3 {
            let dev = x.device();
            let mean = Tensor::new(&IMAGENET_MEAN, dev)?.reshape((1, 3, 1, 1))?;
            let std = Tensor::new(&IMAGENET_STD, dev)?.reshape((1, 3, 1, 1))?;
            x = x.broadcast_sub(&mean)?.broadcast_div(&std)?;
        }
        for u in &self.units {
            let branch = u.conv2.forward(&u.conv1.forward(&x)?.relu()?)?;
            let skip = match &u.shortcut {
                Some(s) => s.forward(&x)?,
                None => x.clone(),
            };
            x = (skip + branch)?.relu()?;
        }
        let pooled = x.mean(3)?.mean(2)?;
        Ok(self.head.fwd_ops(&pooled)?)
    }

    /// Every variable by name.
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        let mut v = Vec::new();
        for (i, u) in self.units.iter().enumerate() {
            v.extend(u.conv1.named(&format!("student.unit.{i}.conv1")));
            v.extend(u.conv2.named(&format!("student.unit.{i}.conv2")));
            if let Some(s) = &u.shortcut {
                v.extend(s.named(&format!("student.unit.{i}.shortcut")));
            }
        }
        v.extend(self.head.named("student.head"));
        v
    }

    /// Every variable.
    pub fn vars(&self) -> Vec<Var> {
        self.named_vars().into_iter().map(|(_, v)| v).collect()
    }

    /// Number of parameters.
    pub fn param_count(&self) -> usize {
        param_count(&self.vars())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_student_has_about_1_1m_parameters() {
        let s = StudentCnn::new(&StudentConfig::paper(), &Device::Cpu).unwrap();
        assert_eq!(s.param_count(), 1_105_392);
        let small = StudentCnn::new(&StudentConfig::small(), &Device::Cpu).unwrap();
        assert_eq!(small.param_count(), 321_072);
        let y = small
            .forward(&Tensor::zeros((2, 3, 64, 64), DType::F32, &Device::Cpu).unwrap())
            .unwrap();
        assert_eq!(y.dims(), [2, 128]);
    }

    /// A frame's outputs do not depend on the batch it is in, to the bit: the replay caches
    /// them row by row as steps arrive and in runs of rows when it refreshes
    /// (`FeatureCache`'s contract). Variant-sensitive: scripts/test-kernels.sh runs it per
    /// kernel variant.
    #[test]
    fn outputs_do_not_depend_on_the_batch() {
        let dev = Device::Cpu;
        let s = StudentCnn::new(&StudentConfig::small(), &dev).unwrap();
        // the zero-initialised second convolutions would hide half the net
        let mut noise = Noise::new(3);
        for v in s.vars() {
            let w = noise.randn(v.dims(), DType::F32, &dev).unwrap();
            v.set(&w.affine(0.1, 0.0).unwrap()).unwrap();
        }
        let x = noise.rand((37, 3, 64, 64), DType::F32, &dev).unwrap();
        let all = s.forward(&x).unwrap().to_vec2::<f32>().unwrap();
        assert!(all[0].iter().any(|v| *v != 0.0));
        for (start, len) in [(0, 1), (5, 1), (36, 1), (30, 7), (3, 16)] {
            let part = s
                .forward(&x.narrow(0, start, len).unwrap())
                .unwrap()
                .to_vec2::<f32>()
                .unwrap();
            for (k, row) in part.iter().enumerate() {
                assert_eq!(
                    row,
                    &all[start + k],
                    "frame {} in a batch of {len}",
                    start + k
                );
            }
        }
    }
}
