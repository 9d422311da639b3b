//! Frames to the backbone's input: resized to a multiple of the patch size (PIL-style
//! antialiased bicubic) and normalised with the ImageNet mean and std, as the DINOv2 image
//! processor does.

use candle_core::{DType, Tensor};
use serde::{Deserialize, Serialize};

use crate::resize::{resize, Resample};
use crate::{GroundingError, Result};

/// ImageNet normalisation constants, as the DINOv2 image processor uses.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet standard deviations.
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// How frames are brought to the backbone: resized to a multiple of the patch size (PIL-style
/// antialiased bicubic) and normalised with the ImageNet mean and std.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Preprocess {
    /// The square side to resize to (a multiple of the patch size); `None` rounds each side
    /// to the nearest multiple of the patch size (64 → 70, 224 stays 224).
    pub size: Option<usize>,
    /// Per-channel mean subtracted from pixels in `[0, 1]`.
    pub mean: [f32; 3],
    /// Per-channel std divided by.
    pub std: [f32; 3],
}

impl Default for Preprocess {
    fn default() -> Self {
        Self {
            size: None,
            mean: IMAGENET_MEAN,
            std: IMAGENET_STD,
        }
    }
}

impl Preprocess {
    /// Checks the target size against the patch size.
    pub fn validate(&self, patch: usize) -> Result<()> {
        if let Some(s) = self.size {
            if s == 0 || s % patch != 0 {
                return Err(GroundingError::invalid(
                    "Preprocess.size",
                    format!("{s} is not a positive multiple of the patch size {patch}"),
                ));
            }
        }
        if self.std.iter().any(|s| !crate::nn::positive(f64::from(*s))) {
            return Err(GroundingError::invalid(
                "Preprocess.std",
                "must be positive",
            ));
        }
        Ok(())
    }

    /// The resized `(H, W)` for an input of `(h, w)`.
    pub fn target(&self, h: usize, w: usize, patch: usize) -> (usize, usize) {
        match self.size {
            Some(s) => (s, s),
            None => {
                let round =
                    |x: usize| (((x as f64) / patch as f64).round() as usize).max(1) * patch;
                (round(h), round(w))
            }
        }
    }

    /// Frames `[N, C, H, W]` in `[0, 1]` (C = 1 is repeated to RGB) → normalised `[N, 3, H', W']`.
    pub fn apply(&self, pixels: &Tensor, patch: usize) -> Result<Tensor> {
        let (_, c, h, w) = pixels
            .dims4()
            .map_err(|_| girl_traits::Error::shape("pixels", "[N, C, H, W]", pixels.dims()))?;
        let x = pixels.to_dtype(DType::F32)?;
        let x = match c {
            3 => x,
            1 => x.repeat((1, 3, 1, 1))?,
            _ => return Err(girl_traits::Error::shape("pixels channels", "1 or 3", c).into()),
        };
        let (th, tw) = self.target(h, w, patch);
        let x = resize(&x, th, tw, Resample::AntialiasBicubic)?;
        let dev = x.device();
        let mean = Tensor::new(&self.mean, dev)?.reshape((1, 3, 1, 1))?;
        let std = Tensor::new(&self.std, dev)?.reshape((1, 3, 1, 1))?;
        Ok(x.broadcast_sub(&mean)?.broadcast_div(&std)?)
    }
}
