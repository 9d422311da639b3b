//! The model's parameters: named candle [`Var`]s, grouped, and the tensor views the forward
//! pass reads (tracked for training, or detached for evaluation).

use std::collections::BTreeMap;

use candle_core::{DType, Device, Tensor, Var};
use girl_traits::Noise;
use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::RssmConfig;
use girl_nn::dense::DenseAct;

/// The parameter groups of the world model; every variable name starts with its group's prefix.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ParamGroup {
    /// Observation encoders (CNN + MLP for pixels, MLP for states).
    Encoder,
    /// The GRU cell.
    Gru,
    /// The posterior head `q_φ(z | h, o)`.
    Posterior,
    /// The K base dynamics heads `μ⁰_k(h)`, `σ_k(h)` of the prior.
    PriorBase,
    /// The K cross-modal gates `W_g σ(W_c c + b_c)` (eq:gate).
    PriorGate,
    /// Observation decoders.
    Decoder,
    /// The reward head.
    Reward,
    /// The episode-continue head.
    Continue,
    /// The semantic head `Ψ(h) → ĉ`.
    Semantic,
    /// The consistency projector `f_ψ(z)`.
    Projector,
}

impl ParamGroup {
    /// Every group.
    pub const ALL: [ParamGroup; 10] = [
        Self::Encoder,
        Self::Gru,
        Self::Posterior,
        Self::PriorBase,
        Self::PriorGate,
        Self::Decoder,
        Self::Reward,
        Self::Continue,
        Self::Semantic,
        Self::Projector,
    ];

    /// The name prefix of the group's variables.
    pub fn prefix(self) -> &'static str {
        match self {
            Self::Encoder => "encoder.",
            Self::Gru => "gru.",
            Self::Posterior => "posterior.",
            Self::PriorBase => "prior.base.",
            Self::PriorGate => "prior.gate.",
            Self::Decoder => "decoder.",
            Self::Reward => "reward.",
            Self::Continue => "continue.",
            Self::Semantic => "semantic.",
            Self::Projector => "projector.",
        }
    }

    /// Whether the variable `name` belongs to this group.
    pub fn contains(self, name: &str) -> bool {
        name.starts_with(self.prefix())
    }
}

/// Where parameter tensors come from while [`Params`] is assembled.
pub(crate) trait Source {
    /// The tensor named `name` of shape `shape`; new ones are drawn `U(−bound, bound)`.
    fn get(&mut self, name: &str, shape: &[usize], bound: f64) -> Result<Tensor>;
}

/// Creates fresh variables, seeded.
pub(crate) struct Init<'a> {
    pub vars: &'a mut BTreeMap<String, Var>,
    pub noise: Noise,
    pub device: Device,
}

impl Source for Init<'_> {
    fn get(&mut self, name: &str, shape: &[usize], bound: f64) -> Result<Tensor> {
        let u = self.noise.rand(shape, DType::F32, &self.device)?;
        let t = u.affine(2.0 * bound, -bound)?;
        let var = Var::from_tensor(&t)?;
        let out = var.as_tensor().clone();
        self.vars.insert(name.to_string(), var);
        Ok(out)
    }
}

/// Reads existing variables, tracked or detached.
pub(crate) struct View<'a> {
    pub vars: &'a BTreeMap<String, Var>,
    pub detach: bool,
}

impl Source for View<'_> {
    fn get(&mut self, name: &str, _shape: &[usize], _bound: f64) -> Result<Tensor> {
        let v = self.vars.get(name).ok_or_else(|| {
            crate::error::invalid("parameter", format!("`{name}` is not in the model"))
        })?;
        Ok(if self.detach {
            v.as_tensor().detach()
        } else {
            v.as_tensor().clone()
        })
    }
}

pub(crate) use girl_nn::Linear;

/// The layer `name` (`{name}.weight` `[in, out]`, `{name}.bias` `[out]` when `bias`) from `src`,
/// both drawn from U(±1/√in) by an initialising source.
pub(crate) fn linear(
    src: &mut dyn Source,
    name: &str,
    input: usize,
    output: usize,
    bias: bool,
) -> Result<Linear> {
    let bound = 1.0 / (input as f64).sqrt();
    let w = src.get(&format!("{name}.weight"), &[input, output], bound)?;
    let b = if bias {
        Some(src.get(&format!("{name}.bias"), &[output], bound)?)
    } else {
        None
    };
    Ok(Linear::new(w, b)?)
}

/// Two linear layers with an activation between.
#[derive(Clone, Debug)]
pub(crate) struct Mlp2 {
    pub l1: Linear,
    pub l2: Linear,
    pub act: DenseAct,
}

impl Mlp2 {
    pub fn new(src: &mut dyn Source, name: &str, dims: [usize; 3], act: DenseAct) -> Result<Self> {
        Ok(Self {
            l1: linear(src, &format!("{name}.0"), dims[0], dims[1], true)?,
            l2: linear(src, &format!("{name}.1"), dims[1], dims[2], true)?,
            act,
        })
    }

    pub fn fwd(&self, x: &Tensor) -> Result<Tensor> {
        Ok(self.l2.fwd(&self.l1.fwd_act(x, self.act)?)?)
    }
}

/// A conv (or transposed conv) layer: PyTorch-layout kernel and bias.
#[derive(Clone, Debug)]
pub(crate) struct Conv {
    pub w: Tensor,
    pub b: Tensor,
}

impl Conv {
    /// `[C_out, C_in, 4, 4]` for a conv, `[C_in, C_out, 4, 4]` for a transposed one.
    pub fn new(
        src: &mut dyn Source,
        name: &str,
        dims: [usize; 2],
        fan_in: usize,
        out_ch: usize,
    ) -> Result<Self> {
        let bound = 1.0 / ((fan_in * 16) as f64).sqrt();
        Ok(Self {
            w: src.get(&format!("{name}.weight"), &[dims[0], dims[1], 4, 4], bound)?,
            b: src.get(&format!("{name}.bias"), &[out_ch], bound)?,
        })
    }
}

/// The pixel encoder: three 4×4 stride-2 convs (depth, 2·depth, 4·depth), then an MLP.
#[derive(Clone, Debug)]
pub(crate) struct CnnEncoder {
    pub convs: Vec<Conv>,
    pub mlp: Mlp2,
}

/// The pixel decoder: an MLP to the last conv's shape, then three 4×4 stride-2 transposed convs.
#[derive(Clone, Debug)]
pub(crate) struct CnnDecoder {
    pub mlp: Mlp2,
    pub convs: Vec<Conv>,
}

/// The K prior heads, stacked: member k owns columns `k·hidden..(k+1)·hidden` of `base1` and
/// `k·d_g..(k+1)·d_g` of `gate_c`, and row k of `base2_w`, `base2_b`, `gate_g`.
#[derive(Clone, Debug)]
pub(crate) struct PriorParams {
    pub base1: Linear,   // [deter, K·hidden]
    pub base2_w: Tensor, // [K, hidden, 2d]
    pub base2_b: Tensor, // [K, 1, 2d]
    pub gate_c: Linear,  // [cond, K·d_g]
    pub gate_g: Tensor,  // [K, d_g, d]
}

/// Every parameter as the forward pass reads it.
#[derive(Clone, Debug)]
pub(crate) struct Params {
    pub enc_state: Option<Mlp2>,
    pub enc_cnn: Option<CnnEncoder>,
    pub gru: Linear,
    pub post_h: Linear,
    pub post_e: Linear,
    pub post_out: Linear,
    pub prior: PriorParams,
    pub dec_state: Option<Mlp2>,
    pub dec_cnn: Option<CnnDecoder>,
    pub reward: Mlp2,
    pub cont: Mlp2,
    pub semantic: Mlp2,
    pub projector: Mlp2,
}

impl Params {
    pub fn build(c: &RssmConfig, src: &mut dyn Source) -> Result<Self> {
        let (h, d, hid, k) = (c.deter, c.stoch, c.hidden, c.ensemble);
        let enc_state = match c.obs.state_dim {
            Some(ds) => Some(Mlp2::new(
                src,
                "encoder.state",
                [ds, hid, c.embed],
                DenseAct::Elu,
            )?),
            None => None,
        };
        let (enc_cnn, dec_cnn) = match c.obs.pixels {
            Some(p) => {
                let ch = [p.channels, c.cnn_depth, 2 * c.cnn_depth, 4 * c.cnn_depth];
                let side = p.size / 8;
                let flat = ch[3] * side * side;
                let convs = (0..3)
                    .map(|i| {
                        Conv::new(
                            src,
                            &format!("encoder.cnn.{i}"),
                            [ch[i + 1], ch[i]],
                            ch[i],
                            ch[i + 1],
                        )
                    })
                    .collect::<Result<Vec<_>>>()?;
                let mlp = Mlp2::new(src, "encoder.cnn_mlp", [flat, hid, c.embed], DenseAct::Elu)?;
                let dmlp = Mlp2::new(
                    src,
                    "decoder.cnn_mlp",
                    [c.feat_dim(), hid, flat],
                    DenseAct::Elu,
                )?;
                let dconvs = (0..3)
                    .map(|i| {
                        let (cin, cout) = (ch[3 - i], ch[2 - i]);
                        Conv::new(src, &format!("decoder.cnn.{i}"), [cin, cout], cin, cout)
                    })
                    .collect::<Result<Vec<_>>>()?;
                (
                    Some(CnnEncoder { convs, mlp }),
                    Some(CnnDecoder {
                        mlp: dmlp,
                        convs: dconvs,
                    }),
                )
            }
            None => (None, None),
        };
        let gru = linear(src, "gru.0", d + c.action_dim + h, 3 * h, true)?;
        let post_h = linear(src, "posterior.h", h, hid, true)?;
        let post_e = linear(src, "posterior.embed", c.embed_dim(), hid, false)?;
        let post_out = linear(src, "posterior.out", hid, 2 * d, true)?;
        let b2 = 1.0 / (hid as f64).sqrt();
        let prior = PriorParams {
            base1: linear(src, "prior.base.0", h, k * hid, true)?,
            base2_w: src.get("prior.base.1.weight", &[k, hid, 2 * d], b2)?,
            base2_b: src.get("prior.base.1.bias", &[k, 1, 2 * d], b2)?,
            gate_c: linear(src, "prior.gate.c", c.cond_dim(), k * c.d_g, true)?,
            gate_g: src.get(
                "prior.gate.g.weight",
                &[k, c.d_g, d],
                1.0 / (c.d_g as f64).sqrt(),
            )?,
        };
        let dec_state = match c.obs.state_dim {
            Some(ds) => Some(Mlp2::new(
                src,
                "decoder.state",
                [c.feat_dim(), hid, ds],
                DenseAct::Elu,
            )?),
            None => None,
        };
        Ok(Self {
            enc_state,
            enc_cnn,
            gru,
            post_h,
            post_e,
            post_out,
            prior,
            dec_state,
            dec_cnn,
            reward: Mlp2::new(src, "reward", [c.feat_dim(), hid, 1], DenseAct::Elu)?,
            cont: Mlp2::new(src, "continue", [c.feat_dim(), hid, 1], DenseAct::Elu)?,
            semantic: Mlp2::new(src, "semantic", [h, hid, c.d_g], DenseAct::Elu)?,
            projector: Mlp2::new(
                src,
                "projector",
                [d, c.projector_hidden, c.d_g],
                DenseAct::Relu,
            )?,
        })
    }
}
