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

use crate::dinov2_cpu::{cls_forward, LayerRef};
use crate::io::Weights;
use crate::resize::{resize, Resample};
use crate::Result;

mod config;
mod preprocess;

pub use config::Dinov2Config;
pub use preprocess::{Preprocess, IMAGENET_MEAN, IMAGENET_STD};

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

#[cfg(test)]
mod tests;
