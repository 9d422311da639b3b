//! The fields of a Hugging Face DINOv2 `config.json` that shape the model.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{GroundingError, Result};

/// The fields of a Hugging Face DINOv2 `config.json` that shape the model (others are ignored).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Dinov2Config {
    /// Width `d_c` of the tokens (768 for ViT-B/14).
    pub hidden_size: usize,
    /// Number of transformer layers.
    pub num_hidden_layers: usize,
    /// Attention heads per layer.
    pub num_attention_heads: usize,
    /// MLP hidden width over `hidden_size`.
    pub mlp_ratio: f64,
    /// Patch side in pixels (14).
    pub patch_size: usize,
    /// Side of the images the position embeddings were trained for (518 → a 37×37 grid).
    pub image_size: usize,
    /// Input channels (3).
    pub num_channels: usize,
    /// LayerNorm epsilon (1e-6 in every DINOv2 checkpoint).
    pub layer_norm_eps: f64,
    /// Initial value of the layer-scale vectors (only used for random initialisation).
    pub layerscale_value: f64,
    /// Whether query/key/value have biases.
    pub qkv_bias: bool,
    /// The MLP activation (`"gelu"` = exact erf GELU).
    pub hidden_act: String,
    /// SwiGLU MLP (ViT-g/14) instead of fc1–GELU–fc2.
    pub use_swiglu_ffn: bool,
}

impl Default for Dinov2Config {
    fn default() -> Self {
        Self::base()
    }
}

impl Dinov2Config {
    fn vit(hidden: usize, layers: usize, heads: usize) -> Self {
        Self {
            hidden_size: hidden,
            num_hidden_layers: layers,
            num_attention_heads: heads,
            mlp_ratio: 4.0,
            patch_size: 14,
            image_size: 518,
            num_channels: 3,
            layer_norm_eps: 1e-6,
            layerscale_value: 1.0,
            qkv_bias: true,
            hidden_act: "gelu".into(),
            use_swiglu_ffn: false,
        }
    }

    /// `facebook/dinov2-small` (ViT-S/14, d_c = 384).
    pub fn small() -> Self {
        Self::vit(384, 12, 6)
    }

    /// `facebook/dinov2-base` (ViT-B/14, d_c = 768) — the paper's backbone.
    pub fn base() -> Self {
        Self::vit(768, 12, 12)
    }

    /// `facebook/dinov2-large` (ViT-L/14, d_c = 1024).
    pub fn large() -> Self {
        Self::vit(1024, 24, 16)
    }

    /// Reads a Hugging Face `config.json`.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| GroundingError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let cfg: Self = serde_json::from_str(&text).map_err(|source| GroundingError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Rejects configurations the model cannot be built from.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str, why: String| {
            Err(GroundingError::invalid(format!("Dinov2Config.{what}"), why))
        };
        if self.hidden_size == 0
            || self.num_attention_heads == 0
            || self.hidden_size % self.num_attention_heads != 0
        {
            return bad(
                "num_attention_heads",
                format!(
                    "{} heads do not divide hidden_size {}",
                    self.num_attention_heads, self.hidden_size
                ),
            );
        }
        if self.patch_size == 0 || self.image_size < self.patch_size {
            return bad(
                "patch_size",
                format!(
                    "patch {} with image_size {}",
                    self.patch_size, self.image_size
                ),
            );
        }
        if self.num_channels == 0 || self.num_hidden_layers == 0 {
            return bad(
                "num_hidden_layers",
                "layers and channels must be positive".into(),
            );
        }
        if !crate::nn::positive(self.mlp_ratio) || !crate::nn::positive(self.layer_norm_eps) {
            return bad(
                "mlp_ratio",
                "mlp_ratio and layer_norm_eps must be positive".into(),
            );
        }
        if !self.use_swiglu_ffn && self.hidden_act != "gelu" {
            return bad(
                "hidden_act",
                format!("`{}` is not supported (only \"gelu\")", self.hidden_act),
            );
        }
        Ok(())
    }

    /// The MLP hidden width.
    pub fn mlp_hidden(&self) -> usize {
        let h = (self.hidden_size as f64 * self.mlp_ratio) as usize;
        if self.use_swiglu_ffn {
            (h * 2 / 3).div_ceil(8) * 8
        } else {
            h
        }
    }

    /// Side of the checkpoint's square position grid.
    pub fn grid(&self) -> usize {
        self.image_size / self.patch_size
    }

    /// Scalars in the backbone (without the unused mask token).
    pub fn param_count(&self) -> usize {
        let (d, p, c, m) = (
            self.hidden_size,
            self.patch_size,
            self.num_channels,
            self.mlp_hidden(),
        );
        let embed = c * p * p * d + d + d + (self.grid() * self.grid() + 1) * d;
        let mlp = if self.use_swiglu_ffn {
            d * 2 * m + 2 * m + m * d + d
        } else {
            d * m + m + m * d + d
        };
        let layer = 4 * d + 3 * (d * d + d) + d * d + d + 2 * d + mlp;
        embed + self.num_hidden_layers * layer + 2 * d
    }
}
