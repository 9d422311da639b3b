//! The GIRL grounder of eq:ct: `c = LN(W_proj Φ(o) + b_proj)` with a frozen DINOv2 Φ.

use std::path::PathBuf;
use std::sync::Arc;

use candle_core::{Device, Tensor, Var};
use girl_traits::{FeatureCache, Grounder, GrounderInput, Noise, ObsBatch};
use serde::{Deserialize, Serialize};

use crate::dinov2::{Dinov2Backbone, Dinov2Config, Preprocess};
use crate::proj::Projection;
use crate::{GroundingError, Result};

/// How to build a [`Dinov2Grounder`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Dinov2GrounderConfig {
    /// The `model.safetensors` of a `facebook/dinov2-*` checkpoint.
    pub weights: PathBuf,
    /// Its `config.json`; `None` reads `config.json` beside the weights.
    pub config: Option<PathBuf>,
    /// `d_g` (128).
    pub d_g: usize,
    /// Resizing and normalisation of frames.
    pub preprocess: Preprocess,
    /// Images per backbone forward (bounds the attention's memory).
    pub chunk: usize,
    /// Seed of `W_proj`'s initialisation.
    pub seed: u64,
}

impl Default for Dinov2GrounderConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl Dinov2GrounderConfig {
    /// The paper's: ViT-B/14 weights at `dinov2-base/model.safetensors`, d_g = 128.
    pub fn paper() -> Self {
        Self {
            weights: PathBuf::from("dinov2-base/model.safetensors"),
            config: None,
            d_g: 128,
            preprocess: Preprocess::default(),
            chunk: 64,
            seed: 0,
        }
    }

    /// A CPU-friendly setting: ViT-S/14 weights, frames kept at 56×56 (16 patches).
    pub fn small() -> Self {
        Self {
            weights: PathBuf::from("dinov2-small/model.safetensors"),
            preprocess: Preprocess {
                size: Some(56),
                ..Preprocess::default()
            },
            ..Self::paper()
        }
    }

    /// Rejects nonsense before anything is loaded.
    pub fn validate(&self) -> Result<()> {
        if self.d_g == 0 || self.chunk == 0 {
            return Err(GroundingError::invalid(
                "Dinov2GrounderConfig",
                "d_g and chunk must be positive",
            ));
        }
        self.preprocess.validate(14)
    }

    /// The `config.json` path in use.
    pub fn config_path(&self) -> PathBuf {
        self.config
            .clone()
            .unwrap_or_else(|| self.weights.with_file_name("config.json"))
    }

    /// Loads the backbone and initialises the projection.
    pub fn build(&self, device: &Device) -> Result<Dinov2Grounder> {
        self.validate()?;
        let cfg = Dinov2Config::from_file(self.config_path())?;
        let backbone = Dinov2Backbone::load(cfg, &self.weights, device)?;
        Dinov2Grounder::new(
            Arc::new(backbone),
            self.d_g,
            self.preprocess.clone(),
            self.chunk,
            &mut Noise::new(self.seed),
        )
    }
}

/// `c = LN(W_proj Φ(o) + b_proj)`: only `W_proj`, `b_proj` and the LayerNorm train.
#[derive(Debug)]
pub struct Dinov2Grounder {
    backbone: Arc<Dinov2Backbone>,
    proj: Projection,
    preprocess: Preprocess,
    chunk: usize,
}

impl Dinov2Grounder {
    /// A grounder over a (shared) frozen backbone.
    pub fn new(
        backbone: Arc<Dinov2Backbone>,
        d_g: usize,
        preprocess: Preprocess,
        chunk: usize,
        noise: &mut Noise,
    ) -> Result<Self> {
        preprocess.validate(backbone.config().patch_size)?;
        let proj = Projection::new(noise, backbone.dim(), d_g, backbone.device())?;
        Ok(Self {
            backbone,
            proj,
            preprocess,
            chunk: chunk.max(1),
        })
    }

    /// The frozen backbone.
    pub fn backbone(&self) -> &Arc<Dinov2Backbone> {
        &self.backbone
    }

    /// `W_proj`, `b_proj` and the LayerNorm.
    pub fn projection(&self) -> &Projection {
        &self.proj
    }

    /// Φ(o) for frames `[N, C, H, W]` in `[0, 1]`: `[N, d_c]`, detached, computed `chunk`
    /// images at a time. This is what a replay caches for a frozen backbone.
    pub fn features(&self, pixels: &Tensor) -> Result<Tensor> {
        let n = pixels.dim(0)?;
        if n == 0 {
            return Err(GroundingError::invalid("pixels", "empty batch"));
        }
        let patch = self.backbone.config().patch_size;
        let mut out = Vec::with_capacity(n.div_ceil(self.chunk));
        for start in (0..n).step_by(self.chunk) {
            let len = self.chunk.min(n - start);
            let x = self
                .preprocess
                .apply(&pixels.narrow(0, start, len)?, patch)?;
            out.push(self.backbone.cls(&x)?);
        }
        Ok(Tensor::cat(&out, 0)?.detach())
    }

    /// Cached features checked against the backbone's width: `[N, d_c]`, `N ≥ 1`.
    pub fn checked_features(&self, f: &Tensor) -> Result<Tensor> {
        let d = self.backbone.config().hidden_size;
        match f.dims() {
            [n, c] if *n > 0 && *c == d => Ok(f.detach()),
            dims => Err(GroundingError::invalid(
                "ObsBatch.features",
                format!("cached DINOv2 features {dims:?}, expected [N ≥ 1, {d}]"),
            )),
        }
    }

    /// `c = LN(W_proj f + b_proj)` for cached features `[N, d_c]`.
    pub fn project(&self, features: &Tensor) -> Result<Tensor> {
        self.proj.forward(&features.detach())
    }

    /// Named trainable variables (`dinov2.proj.weight`, …) for checkpoints.
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        self.proj.named("dinov2")
    }
}

impl Grounder for Dinov2Grounder {
    fn dim(&self) -> usize {
        self.proj.out_dim()
    }

    fn input(&self) -> GrounderInput {
        GrounderInput::Pixels
    }

    /// From `obs.features` when present (cached Φ(o)), else from `obs.pixels`.
    fn ground(&self, obs: &ObsBatch) -> girl_traits::Result<Tensor> {
        if let Some(f) = &obs.features {
            return Ok(self.project(&self.checked_features(f)?)?);
        }
        let pixels = obs.pixels.as_ref().ok_or_else(|| {
            girl_traits::Error::invalid("ObsBatch.pixels", "the DINOv2 grounder needs frames")
        })?;
        Ok(self.project(&self.features(pixels)?)?)
    }

    fn vars(&self) -> Vec<Var> {
        self.proj.vars()
    }

    /// The backbone is frozen: its CLS token is cached in the replay.
    fn cache(&self) -> Option<&dyn FeatureCache> {
        Some(self)
    }
}

impl FeatureCache for Dinov2Grounder {
    /// The CLS width `d_c` (768 for B/14).
    fn feature_dim(&self) -> usize {
        self.backbone.config().hidden_size
    }

    fn features(&self, obs: &ObsBatch) -> girl_traits::Result<Tensor> {
        let pixels = obs.pixels.as_ref().ok_or_else(|| {
            girl_traits::Error::invalid("ObsBatch.pixels", "the DINOv2 grounder needs frames")
        })?;
        Ok(Dinov2Grounder::features(self, pixels)?)
    }
}
