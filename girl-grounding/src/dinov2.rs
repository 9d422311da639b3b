//! DINOv2 in the Hugging Face `Dinov2Model` layout (eq:ct's frozen Φ), written for inference.
//!
//! Matches `transformers.Dinov2Model` exactly: tensor names of the `facebook/dinov2-*`
//! checkpoints, LayerNorm eps from `config.json` (1e-6), exact-erf GELU (or SwiGLU for
//! `use_swiglu_ffn`), layer scale, and position embeddings resized with PyTorch's bicubic
//! interpolation (`align_corners=False`, A = −0.75) whenever the patch grid differs from the
//! checkpoint's. Φ(o) is the `pooler_output`: the CLS token after the final LayerNorm.
//!
//! The backbone holds plain tensors, not `Var`s, and its output is detached: no gradient can
//! reach it.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Mutex;

use candle_core::{DType, Device, Tensor, D};
use girl_traits::Noise;
use serde::{Deserialize, Serialize};

use crate::dinov2_cpu::{cls_forward, LayerRef};
use crate::io::Weights;
use crate::resize::{resize, Resample};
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

enum Mlp {
    Gelu {
        fc1: (Tensor, Tensor),
        fc2: (Tensor, Tensor),
    },
    SwiGlu {
        w_in: (Tensor, Tensor),
        w_out: (Tensor, Tensor),
    },
}

struct Layer {
    norm1: (Tensor, Tensor),
    qkv: (Tensor, Tensor),
    out: (Tensor, Tensor),
    ls1: Tensor,
    norm2: (Tensor, Tensor),
    mlp: Mlp,
    ls2: Tensor,
}

/// `x [M, in] · w [in, out] + b` with `w` stored transposed (contiguous `[in, out]`).
fn dense(x: &Tensor, wb: &(Tensor, Tensor)) -> Result<Tensor> {
    Ok(x.matmul(&wb.0)?.broadcast_add(&wb.1)?)
}

/// The frozen DINOv2 backbone Φ.
pub struct Dinov2Backbone {
    cfg: Dinov2Config,
    patch: (Tensor, Tensor),
    cls: Tensor,
    pos: Tensor,
    layers: Vec<Layer>,
    norm: (Tensor, Tensor),
    pos_cache: Mutex<HashMap<(usize, usize), Tensor>>,
    device: Device,
}

impl std::fmt::Debug for Dinov2Backbone {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Dinov2Backbone")
            .field("cfg", &self.cfg)
            .finish_non_exhaustive()
    }
}

impl Dinov2Backbone {
    /// Loads a `facebook/dinov2-*` safetensors file (names as `Dinov2Model.state_dict()`, with
    /// or without a `dinov2.` prefix; transformers-5 names `q_proj`/`o_proj`/`gate_proj` also
    /// accepted). A missing tensor or a wrong shape is an error naming the file and tensor.
    pub fn load(cfg: Dinov2Config, weights: impl AsRef<Path>, device: &Device) -> Result<Self> {
        cfg.validate()?;
        let mut w = Weights::load(weights, device)?;
        if !w.contains("embeddings.cls_token")
            && w.names().any(|n| n == "dinov2.embeddings.cls_token")
        {
            w.set_prefix("dinov2.");
        }
        Self::from_weights(cfg, &w)
    }

    /// Builds the backbone from tensors already read.
    pub fn from_weights(cfg: Dinov2Config, w: &Weights) -> Result<Self> {
        cfg.validate()?;
        let (d, p, c, m) = (
            cfg.hidden_size,
            cfg.patch_size,
            cfg.num_channels,
            cfg.mlp_hidden(),
        );
        let lin = |name: &str, out: usize, inp: usize| -> Result<(Tensor, Tensor)> {
            let wt = w.get(&format!("{name}.weight"), &[out, inp])?;
            let b = w.get(&format!("{name}.bias"), &[out])?;
            Ok((wt.t()?.contiguous()?, b))
        };
        // Older (hub) names first, transformers-5 names as the fallback.
        let pick = |old: &str, new: &str| {
            if w.contains(&format!("{old}.weight")) || !w.contains(&format!("{new}.weight")) {
                old.to_string()
            } else {
                new.to_string()
            }
        };
        let ln = |name: &str| -> Result<(Tensor, Tensor)> {
            Ok((
                w.get(&format!("{name}.weight"), &[d])?,
                w.get(&format!("{name}.bias"), &[d])?,
            ))
        };

        let pw = w.get(
            "embeddings.patch_embeddings.projection.weight",
            &[d, c, p, p],
        )?;
        let patch = (
            pw.reshape((d, c * p * p))?.t()?.contiguous()?,
            w.get("embeddings.patch_embeddings.projection.bias", &[d])?,
        );
        let cls = w.get("embeddings.cls_token", &[1, 1, d])?;
        let g = cfg.grid();
        let pos = w.get("embeddings.position_embeddings", &[1, g * g + 1, d])?;

        let mut layers = Vec::with_capacity(cfg.num_hidden_layers);
        for i in 0..cfg.num_hidden_layers {
            let pre = format!("encoder.layer.{i}");
            let att = format!("{pre}.attention");
            let qn = pick(&format!("{att}.attention.query"), &format!("{att}.q_proj"));
            let kn = pick(&format!("{att}.attention.key"), &format!("{att}.k_proj"));
            let vn = pick(&format!("{att}.attention.value"), &format!("{att}.v_proj"));
            let on = pick(&format!("{att}.output.dense"), &format!("{att}.o_proj"));
            let qkv_w = |n: &str| w.get(&format!("{n}.weight"), &[d, d]);
            let qkv_b = |n: &str| -> Result<Tensor> {
                if cfg.qkv_bias {
                    w.get(&format!("{n}.bias"), &[d])
                } else {
                    Ok(Tensor::zeros(d, DType::F32, &Device::Cpu)?.to_device(pw.device())?)
                }
            };
            let qkv_weight = Tensor::cat(&[qkv_w(&qn)?, qkv_w(&kn)?, qkv_w(&vn)?], 0)?
                .t()?
                .contiguous()?;
            let qkv_bias = Tensor::cat(&[qkv_b(&qn)?, qkv_b(&kn)?, qkv_b(&vn)?], 0)?;
            let mlp = if cfg.use_swiglu_ffn {
                if w.contains(&format!("{pre}.mlp.weights_in.weight")) {
                    Mlp::SwiGlu {
                        w_in: lin(&format!("{pre}.mlp.weights_in"), 2 * m, d)?,
                        w_out: lin(&format!("{pre}.mlp.weights_out"), d, m)?,
                    }
                } else {
                    let (gw, gb) = lin(&format!("{pre}.mlp.gate_proj"), m, d)?;
                    let (uw, ub) = lin(&format!("{pre}.mlp.up_proj"), m, d)?;
                    Mlp::SwiGlu {
                        w_in: (Tensor::cat(&[gw, uw], 1)?, Tensor::cat(&[gb, ub], 0)?),
                        w_out: lin(&format!("{pre}.mlp.down_proj"), d, m)?,
                    }
                }
            } else {
                Mlp::Gelu {
                    fc1: lin(&format!("{pre}.mlp.fc1"), m, d)?,
                    fc2: lin(&format!("{pre}.mlp.fc2"), d, m)?,
                }
            };
            layers.push(Layer {
                norm1: ln(&format!("{pre}.norm1"))?,
                qkv: (qkv_weight, qkv_bias),
                out: lin(&on, d, d)?,
                ls1: w.get(&format!("{pre}.layer_scale1.lambda1"), &[d])?,
                norm2: ln(&format!("{pre}.norm2"))?,
                mlp,
                ls2: w.get(&format!("{pre}.layer_scale2.lambda1"), &[d])?,
            });
        }
        let norm = ln("layernorm")?;
        let device = pw.device().clone();
        Ok(Self {
            cfg,
            patch,
            cls,
            pos,
            layers,
            norm,
            pos_cache: Mutex::new(HashMap::new()),
            device,
        })
    }

    /// A backbone with random weights initialised as Hugging Face does (N(0, 0.02) weights and
    /// embeddings, zero biases, unit LayerNorms, layer scale at `layerscale_value`) — for
    /// benchmarks and tests; a real run loads a checkpoint.
    pub fn random(cfg: Dinov2Config, noise: &mut Noise, device: &Device) -> Result<Self> {
        cfg.validate()?;
        let (d, p, c, m) = (
            cfg.hidden_size,
            cfg.patch_size,
            cfg.num_channels,
            cfg.mlp_hidden(),
        );
        let mut t = HashMap::new();
        let mut randn =
            |name: String, dims: &[usize], t: &mut HashMap<String, Tensor>| -> Result<()> {
                t.insert(name, (noise.randn(dims, DType::F32, device)? * 0.02)?);
                Ok(())
            };
        let fill =
            |name: String, dims: &[usize], v: f64, t: &mut HashMap<String, Tensor>| -> Result<()> {
                t.insert(name, (Tensor::ones(dims, DType::F32, device)? * v)?);
                Ok(())
            };
        randn(
            "embeddings.patch_embeddings.projection.weight".into(),
            &[d, c, p, p],
            &mut t,
        )?;
        fill(
            "embeddings.patch_embeddings.projection.bias".into(),
            &[d],
            0.0,
            &mut t,
        )?;
        randn("embeddings.cls_token".into(), &[1, 1, d], &mut t)?;
        randn(
            "embeddings.position_embeddings".into(),
            &[1, cfg.grid() * cfg.grid() + 1, d],
            &mut t,
        )?;
        let mut linear =
            |name: String, out: usize, inp: usize, t: &mut HashMap<String, Tensor>| -> Result<()> {
                randn(format!("{name}.weight"), &[out, inp], t)?;
                fill(format!("{name}.bias"), &[out], 0.0, t)
            };
        for i in 0..cfg.num_hidden_layers {
            let pre = format!("encoder.layer.{i}");
            for n in ["query", "key", "value"] {
                linear(format!("{pre}.attention.attention.{n}"), d, d, &mut t)?;
            }
            linear(format!("{pre}.attention.output.dense"), d, d, &mut t)?;
            if cfg.use_swiglu_ffn {
                linear(format!("{pre}.mlp.weights_in"), 2 * m, d, &mut t)?;
                linear(format!("{pre}.mlp.weights_out"), d, m, &mut t)?;
            } else {
                linear(format!("{pre}.mlp.fc1"), m, d, &mut t)?;
                linear(format!("{pre}.mlp.fc2"), d, m, &mut t)?;
            }
            for n in ["norm1", "norm2"] {
                fill(format!("{pre}.{n}.weight"), &[d], 1.0, &mut t)?;
                fill(format!("{pre}.{n}.bias"), &[d], 0.0, &mut t)?;
            }
            for n in ["layer_scale1", "layer_scale2"] {
                fill(
                    format!("{pre}.{n}.lambda1"),
                    &[d],
                    cfg.layerscale_value,
                    &mut t,
                )?;
            }
        }
        fill("layernorm.weight".into(), &[d], 1.0, &mut t)?;
        fill("layernorm.bias".into(), &[d], 0.0, &mut t)?;
        Self::from_weights(cfg, &Weights::from_tensors("<random>", t))
    }

    /// The configuration.
    pub fn config(&self) -> &Dinov2Config {
        &self.cfg
    }

    /// `d_c`.
    pub fn dim(&self) -> usize {
        self.cfg.hidden_size
    }

    /// The device the weights live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Position embeddings for a `gh × gw` patch grid, `[1 + gh·gw, d]` (bicubic as HF).
    fn positions(&self, gh: usize, gw: usize) -> Result<Tensor> {
        let g = self.cfg.grid();
        let d = self.cfg.hidden_size;
        if (gh, gw) == (g, g) {
            return Ok(self.pos.squeeze(0)?);
        }
        let mut cache = self.pos_cache.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(t) = cache.get(&(gh, gw)) {
            return Ok(t.clone());
        }
        let pos = self.pos.squeeze(0)?;
        let cls = pos.narrow(0, 0, 1)?;
        let grid = pos.narrow(0, 1, g * g)?.t()?.reshape((d, g, g))?; // [d, g, g]
        let grid = resize(&grid, gh, gw, Resample::TorchBicubic)?; // [d, gh, gw]
        let grid = grid.reshape((d, gh * gw))?.t()?;
        let out = Tensor::cat(&[cls, grid], 0)?.contiguous()?;
        cache.insert((gh, gw), out.clone());
        Ok(out)
    }

    /// The token embeddings `[N, 1 + patches, d]` (CLS first, positions added) that enter the
    /// first layer.
    fn tokens(&self, pixels: &Tensor) -> Result<Tensor> {
        let (n, c, h, w) = pixels.dims4().map_err(|_| {
            girl_traits::Error::shape("DINOv2 pixels", "[N, C, H, W]", pixels.dims())
        })?;
        let (p, d) = (self.cfg.patch_size, self.cfg.hidden_size);
        if c != self.cfg.num_channels {
            return Err(girl_traits::Error::shape(
                "DINOv2 pixels channels",
                self.cfg.num_channels,
                c,
            )
            .into());
        }
        let (gh, gw) = (h / p, w / p);
        if n == 0 || gh == 0 || gw == 0 {
            return Err(girl_traits::Error::shape(
                "DINOv2 pixels",
                format!("N ≥ 1 and H, W ≥ {p}"),
                pixels.dims(),
            )
            .into());
        }
        let x = pixels
            .to_dtype(DType::F32)?
            .narrow(2, 0, gh * p)?
            .narrow(3, 0, gw * p)?;
        // Patchify: [N, C, gh, p, gw, p] → [N, gh, gw, C, p, p] → [N·gh·gw, C·p·p].
        let x = x
            .reshape((n * c, gh, p, gw, p))?
            .permute((0, 1, 3, 2, 4))?
            .reshape((n, c, gh * gw, p * p))?;
        let x = x
            .permute((0, 2, 1, 3))?
            .contiguous()?
            .reshape((n * gh * gw, c * p * p))?;
        let x = dense(&x, &self.patch)?.reshape((n, gh * gw, d))?;
        let cls = self.cls.broadcast_as((n, 1, d))?;
        let x = Tensor::cat(&[cls, x], 1)?;
        Ok(x.broadcast_add(&self.positions(gh, gw)?.unsqueeze(0)?)?)
    }

    /// The full output `last_hidden_state` after the final LayerNorm, `[N, 1 + patches, d]`,
    /// for normalised pixels `[N, C, H, W]` (rows/columns past a multiple of the patch size are
    /// dropped, as the strided convolution does). This is the candle path on any device; on the
    /// CPU [`Dinov2Backbone::cls`] takes a faster inference-only path with the same result.
    pub fn forward(&self, pixels: &Tensor) -> Result<Tensor> {
        let mut x = self.tokens(pixels)?;
        for layer in &self.layers {
            x = self.layer(layer, &x)?;
        }
        let eps = self.cfg.layer_norm_eps as f32;
        Ok(candle_nn::ops::layer_norm(
            &x,
            &self.norm.0,
            &self.norm.1,
            eps,
        )?)
    }

    fn layer(&self, l: &Layer, x: &Tensor) -> Result<Tensor> {
        let (n, t, d) = x.dims3()?;
        let heads = self.cfg.num_attention_heads;
        let dh = d / heads;
        let eps = self.cfg.layer_norm_eps as f32;
        let h = candle_nn::ops::layer_norm(x, &l.norm1.0, &l.norm1.1, eps)?.reshape((n * t, d))?;
        let qkv = dense(&h, &l.qkv)?
            .reshape((n, t, 3, heads, dh))?
            .permute((2, 0, 3, 1, 4))?; // [3, N, H, T, dh]
        let q = (qkv.get(0)?.contiguous()? * (dh as f64).powf(-0.5))?;
        // Kᵀ made contiguous once: a strided right operand halves the batched matmul's speed.
        let kt = qkv.get(1)?.t()?.contiguous()?;
        let v = qkv.get(2)?.contiguous()?;
        let att = candle_nn::ops::softmax_last_dim(&q.matmul(&kt)?)?;
        let a = att.matmul(&v)?.transpose(1, 2)?.reshape((n * t, d))?; // [N·T, d]
        let a = dense(&a, &l.out)?
            .broadcast_mul(&l.ls1)?
            .reshape((n, t, d))?;
        let x = (x + a)?;
        let h = candle_nn::ops::layer_norm(&x, &l.norm2.0, &l.norm2.1, eps)?.reshape((n * t, d))?;
        let h = match &l.mlp {
            Mlp::Gelu { fc1, fc2 } => dense(&dense(&h, fc1)?.gelu_erf()?, fc2)?,
            Mlp::SwiGlu { w_in, w_out } => {
                let m = self.cfg.mlp_hidden();
                let z = dense(&h, w_in)?;
                let g = z.narrow(D::Minus1, 0, m)?.silu()?;
                let u = z.narrow(D::Minus1, m, m)?;
                dense(&(g * u)?, w_out)?
            }
        };
        let h = h.broadcast_mul(&l.ls2)?.reshape((n, t, d))?;
        Ok((x + h)?)
    }

    /// Φ(o): the CLS token of the normalised output (`pooler_output`), `[N, d_c]`, detached.
    pub fn cls(&self, pixels: &Tensor) -> Result<Tensor> {
        if !self.device.is_cpu() {
            return Ok(self.forward(pixels)?.narrow(1, 0, 1)?.squeeze(1)?.detach());
        }
        let layers: Vec<LayerRef<'_>> = self
            .layers
            .iter()
            .map(|l| {
                let (fc1, swiglu, fc2) = match &l.mlp {
                    Mlp::Gelu { fc1, fc2 } => (fc1, false, fc2),
                    Mlp::SwiGlu { w_in, w_out } => (w_in, true, w_out),
                };
                LayerRef {
                    norm1: (&l.norm1.0, &l.norm1.1),
                    qkv: (&l.qkv.0, &l.qkv.1),
                    out: (&l.out.0, &l.out.1),
                    ls1: &l.ls1,
                    norm2: (&l.norm2.0, &l.norm2.1),
                    fc1: (&fc1.0, &fc1.1),
                    swiglu,
                    fc2: (&fc2.0, &fc2.1),
                    ls2: &l.ls2,
                }
            })
            .collect();
        cls_forward(
            &self.tokens(pixels)?.detach(),
            &layers,
            (&self.norm.0, &self.norm.1),
            self.cfg.num_attention_heads,
            self.cfg.mlp_hidden(),
            self.cfg.layer_norm_eps as f32,
        )
    }
}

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

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> Dinov2Config {
        Dinov2Config {
            hidden_size: 16,
            num_hidden_layers: 2,
            num_attention_heads: 2,
            image_size: 28,
            ..Dinov2Config::base()
        }
    }

    #[test]
    fn param_counts_match_the_checkpoints() {
        // facebook/dinov2-base has 86,580,480 parameters including the 768-entry mask token.
        assert_eq!(Dinov2Config::base().param_count() + 768, 86_580_480);
        assert_eq!(Dinov2Config::small().param_count() + 384, 22_056_576);
    }

    #[test]
    fn random_backbone_runs_at_any_grid() {
        let b = Dinov2Backbone::random(tiny(), &mut Noise::new(0), &Device::Cpu).unwrap();
        for (h, w) in [(28, 28), (42, 28), (14, 56), (30, 29)] {
            let x = Tensor::zeros((2, 3, h, w), DType::F32, &Device::Cpu).unwrap();
            let y = b.forward(&x).unwrap();
            assert_eq!(y.dims(), [2, 1 + (h / 14) * (w / 14), 16]);
        }
        assert!(b
            .forward(&Tensor::zeros((1, 3, 10, 10), DType::F32, &Device::Cpu).unwrap())
            .is_err());
        assert!(b
            .forward(&Tensor::zeros((1, 2, 28, 28), DType::F32, &Device::Cpu).unwrap())
            .is_err());
    }

    #[test]
    fn cpu_inference_path_matches_the_candle_path() {
        for swiglu in [false, true] {
            let cfg = Dinov2Config {
                use_swiglu_ffn: swiglu,
                layerscale_value: 0.7,
                ..tiny()
            };
            let b = Dinov2Backbone::random(cfg, &mut Noise::new(3), &Device::Cpu).unwrap();
            for (n, h, w) in [(3, 28, 28), (2, 30, 43), (1, 14, 14), (2, 126, 130)] {
                let x = Noise::new(4)
                    .randn((n, 3, h, w), DType::F32, &Device::Cpu)
                    .unwrap();
                let want: Vec<f32> = b
                    .forward(&x)
                    .unwrap()
                    .narrow(1, 0, 1)
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1()
                    .unwrap();
                let got: Vec<f32> = b.cls(&x).unwrap().flatten_all().unwrap().to_vec1().unwrap();
                assert_eq!(got.len(), n * 16);
                let err = got
                    .iter()
                    .zip(&want)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0f32, f32::max);
                assert!(err < 1e-4, "swiglu {swiglu}, {n}×{h}×{w}: max error {err}");
            }
        }
    }

    #[test]
    fn missing_tensor_names_file_and_tensor() {
        let b = Weights::from_tensors("/tmp/x.safetensors", HashMap::new());
        let err = Dinov2Backbone::from_weights(tiny(), &b)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("/tmp/x.safetensors")
                && err.contains("embeddings.patch_embeddings.projection.weight"),
            "{err}"
        );
    }

    #[test]
    fn preprocess_rounds_to_patch_multiples() {
        let p = Preprocess::default();
        assert_eq!(p.target(64, 64, 14), (70, 70));
        assert_eq!(p.target(224, 224, 14), (224, 224));
        assert_eq!(p.target(3, 100, 14), (14, 98));
        let x = Tensor::ones((2, 1, 64, 64), DType::F32, &Device::Cpu).unwrap();
        assert_eq!(p.apply(&x, 14).unwrap().dims(), [2, 3, 70, 70]);
        assert!(Preprocess {
            size: Some(50),
            ..p.clone()
        }
        .validate(14)
        .is_err());
    }
}
