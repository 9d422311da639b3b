//! ProprioGIRL's Masked State Autoencoder (eq:msae, sec:details).
//!
//! A window of W = 16 states `[N, W, d_s]` is embedded linearly to d_model = 64, given
//! sinusoidal positions, and passed through four pre-norm Transformer encoder layers (4 heads,
//! feed-forward 256, GELU) and a final LayerNorm. Padding before an episode start
//! (`window_mask = 0`) is excluded from attention, from the embedding and from the loss.
//!
//! * Embedding: `c̃ = mean over real positions of the encoder output ∈ R^64`, then
//!   `c = LN(W_proj c̃ + b_proj) ∈ R^{d_g}`. No masking at grounding time (deterministic).
//! * Loss: a Bernoulli(0.4) temporal mask `m` (drawn from a seeded [`Noise`]) replaces the
//!   masked steps' embeddings by a learned mask token; a two-layer MLP head reconstructs the
//!   states; the ℓ2 loss averages over masked real positions only.
//! * Training: [`MsaeGrounder::pretrain`] (Adam 3·10⁻⁴, 5·10⁴ steps by default) on random-policy
//!   windows, then jointly: the world model's optimiser trains [`Grounder::vars`] on its own
//!   loss plus [`MsaeGrounder::loss`].

use candle_core::{DType, Device, Tensor, Var, D};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use girl_traits::{Grounder, GrounderInput, GrounderTraining, Noise, ObsBatch};
use serde::{Deserialize, Serialize};

use crate::nn::{linear, LayerNorm, Linear};
use crate::proj::Projection;
use crate::{GroundingError, Result};

/// The pretraining schedule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PretrainConfig {
    /// Gradient steps (5·10⁴ in the paper).
    pub steps: usize,
    /// Adam learning rate (3·10⁻⁴).
    pub lr: f64,
    /// Windows per step.
    pub batch: usize,
    /// Record the loss every this many steps in the report.
    pub log_every: usize,
}

impl Default for PretrainConfig {
    fn default() -> Self {
        Self {
            steps: 50_000,
            lr: 3e-4,
            batch: 64,
            log_every: 100,
        }
    }
}

/// c̃: the mean of encoder outputs `h` `[N, W, d]` over each window's real positions (`valid`
/// `[N, W]`).
fn mean_over_real(h: &Tensor, valid: &Tensor) -> Result<Tensor> {
    let v = valid.unsqueeze(2)?;
    Ok(h.broadcast_mul(&v)?.sum(1)?.broadcast_div(&v.sum(1)?)?)
}

/// How to build an [`MsaeGrounder`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MsaeConfig {
    /// State dimension d_s (must be set for the task).
    pub state_dim: usize,
    /// Window length W.
    pub window: usize,
    /// Transformer width.
    pub d_model: usize,
    /// Attention heads.
    pub heads: usize,
    /// Encoder layers.
    pub layers: usize,
    /// Feed-forward width.
    pub ff: usize,
    /// Probability that a time step is masked.
    pub mask_rate: f64,
    /// `d_g`.
    pub d_g: usize,
    /// In an update, c̃_t comes from the masked window, as eq:msae writes it (`MSAE_ξ(s; m)`):
    /// one encoder pass gives both c̃_t and the masked reconstruction. `false` runs the encoder
    /// twice, unmasked for c̃_t and masked for the loss. Acting and DFM read unmasked windows
    /// either way (as dropout is off at test time).
    pub masked_grounding: bool,
    /// The pretraining schedule.
    pub pretrain: PretrainConfig,
    /// Seed of the initialisation.
    pub seed: u64,
}

impl Default for MsaeConfig {
    fn default() -> Self {
        Self::paper(24)
    }
}

impl MsaeConfig {
    /// The paper's MSAE for states of dimension `state_dim` (W 16, 64 wide, 4 heads, 4 layers,
    /// ff 256, mask 0.4, d_g 128).
    pub fn paper(state_dim: usize) -> Self {
        Self {
            state_dim,
            window: 16,
            d_model: 64,
            heads: 4,
            layers: 4,
            ff: 256,
            mask_rate: 0.4,
            d_g: 128,
            masked_grounding: true,
            pretrain: PretrainConfig::default(),
            seed: 0,
        }
    }

    /// A small CPU preset: two layers, 32 wide, 1000 pretraining steps.
    pub fn small(state_dim: usize) -> Self {
        Self {
            d_model: 32,
            layers: 2,
            ff: 64,
            pretrain: PretrainConfig {
                steps: 1000,
                batch: 32,
                ..PretrainConfig::default()
            },
            ..Self::paper(state_dim)
        }
    }

    /// Rejects nonsense.
    pub fn validate(&self) -> Result<()> {
        let bad = |why: &str| Err(GroundingError::invalid("MsaeConfig", why));
        if self.state_dim == 0
            || self.window == 0
            || self.d_model == 0
            || self.layers == 0
            || self.ff == 0
            || self.d_g == 0
        {
            return bad("dimensions must be positive");
        }
        if self.heads == 0 || self.d_model % self.heads != 0 {
            return bad("heads must divide d_model");
        }
        if !(self.mask_rate > 0.0 && self.mask_rate < 1.0) {
            return bad("mask_rate must lie in (0, 1)");
        }
        if !crate::nn::positive(self.pretrain.lr)
            || self.pretrain.batch == 0
            || self.pretrain.log_every == 0
        {
            return bad("pretrain lr, batch and log_every must be positive");
        }
        Ok(())
    }

    /// Builds the grounder.
    pub fn build(&self, device: &Device) -> Result<MsaeGrounder> {
        MsaeGrounder::new(self.clone(), device)
    }
}

struct Block {
    ln1: LayerNorm,
    qkv: Linear,
    out: Linear,
    ln2: LayerNorm,
    ff1: Linear,
    ff2: Linear,
}

impl Block {
    /// The layer's parameters for the fused encoder layer.
    fn params(&self) -> Result<girl_nn::encoder::EncoderParams<'_>> {
        fn lin(l: &Linear) -> Result<(&Tensor, &Tensor)> {
            let b = l.b.as_ref().ok_or_else(|| {
                GroundingError::invalid("MSAE layer", "a linear layer without its bias")
            })?;
            Ok((&l.w, b))
        }
        Ok(girl_nn::encoder::EncoderParams {
            ln1: (self.ln1.weight.as_tensor(), self.ln1.bias.as_tensor()),
            qkv: lin(&self.qkv)?,
            out: lin(&self.out)?,
            ln2: (self.ln2.weight.as_tensor(), self.ln2.bias.as_tensor()),
            ff1: lin(&self.ff1)?,
            ff2: lin(&self.ff2)?,
        })
    }
}

/// Sinusoidal positions `[W, d]` (Vaswani et al.: sin on even, cos on odd features).
pub fn sinusoidal_positions(w: usize, d: usize, device: &Device) -> Result<Tensor> {
    let mut p = vec![0f32; w * d];
    for t in 0..w {
        for i in 0..d {
            let freq = 10000f64.powf(-((i / 2 * 2) as f64) / d as f64);
            let a = t as f64 * freq;
            p[t * d + i] = if i % 2 == 0 { a.sin() } else { a.cos() } as f32;
        }
    }
    Ok(Tensor::from_vec(p, (w, d), device)?)
}

/// The ℓ2 reconstruction loss over masked positions only: `Σ m·mean_d (r − s)² / Σ m` with
/// `recon`, `target` `[N, W, d_s]` and `mask` `[N, W]` (1 = masked and real). Zero (with a
/// graph) when nothing is masked.
pub fn masked_l2(recon: &Tensor, target: &Tensor, mask: &Tensor) -> Result<Tensor> {
    let per_pos = (recon - target)?.sqr()?.mean(D::Minus1)?; // [N, W]
    let total = (per_pos * mask)?.sum_all()?;
    let count = mask.sum_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()?;
    Ok((total / count.max(1.0))?)
}

/// The MSAE loss of one batch, with the mask that was drawn.
#[derive(Clone, Debug)]
pub struct MsaeLoss {
    /// The scalar loss (with a graph to the encoder and head).
    pub loss: Tensor,
    /// The temporal mask `[N, W]` (1 = masked and real).
    pub mask: Tensor,
    /// How many positions were masked.
    pub masked: usize,
}

/// Windows of consecutive states cut from episodes, padded at episode starts.
#[derive(Clone, Debug)]
pub struct WindowDataset {
    /// `[M, W, d_s]`, zeros where padded.
    pub windows: Tensor,
    /// `[M, W]`, 1 for real states, 0 for padding.
    pub valid: Tensor,
}

impl WindowDataset {
    /// One window per step of every episode (`episodes[e][t]` is the state at step t): the W
    /// states ending at t, left-padded with zeros (valid 0) before the episode's first step —
    /// never filled with another episode's states.
    pub fn from_episodes(
        episodes: &[Vec<Vec<f32>>],
        window: usize,
        device: &Device,
    ) -> Result<Self> {
        let d = episodes
            .iter()
            .flatten()
            .next()
            .map(Vec::len)
            .ok_or_else(|| GroundingError::invalid("episodes", "no states"))?;
        let (mut data, mut valid, mut m) = (Vec::new(), Vec::new(), 0usize);
        for (e, ep) in episodes.iter().enumerate() {
            for t in 0..ep.len() {
                for k in 0..window {
                    let src = (t + k + 1).checked_sub(window);
                    match src {
                        Some(s) => {
                            let st = &ep[s];
                            if st.len() != d {
                                return Err(girl_traits::Error::shape(
                                    format!("episode {e} step {s}"),
                                    d,
                                    st.len(),
                                )
                                .into());
                            }
                            data.extend_from_slice(st);
                            valid.push(1f32);
                        }
                        None => {
                            data.extend(std::iter::repeat_n(0f32, d));
                            valid.push(0f32);
                        }
                    }
                }
                m += 1;
            }
        }
        Ok(Self {
            windows: Tensor::from_vec(data, (m, window, d), device)?,
            valid: Tensor::from_vec(valid, (m, window), device)?,
        })
    }

    /// Number of windows.
    pub fn len(&self) -> usize {
        self.windows.dims()[0]
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// What [`MsaeGrounder::pretrain`] did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PretrainReport {
    /// Steps taken.
    pub steps: usize,
    /// Mean loss over each `log_every` steps.
    pub losses: Vec<f32>,
}

/// The MSAE grounder.
pub struct MsaeGrounder {
    cfg: MsaeConfig,
    embed: Linear,
    mask_token: Var,
    pos: Tensor,
    blocks: Vec<Block>,
    ln_f: LayerNorm,
    head1: Linear,
    head2: Linear,
    proj: Projection,
}

impl std::fmt::Debug for MsaeGrounder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MsaeGrounder")
            .field("cfg", &self.cfg)
            .finish_non_exhaustive()
    }
}

impl MsaeGrounder {
    /// A freshly initialised MSAE.
    pub fn new(cfg: MsaeConfig, device: &Device) -> Result<Self> {
        cfg.validate()?;
        let mut noise = Noise::new(cfg.seed);
        let d = cfg.d_model;
        let mut blocks = Vec::new();
        for _ in 0..cfg.layers {
            blocks.push(Block {
                ln1: LayerNorm::new(d, 1e-5, device)?,
                qkv: linear(&mut noise, d, 3 * d, device)?,
                out: linear(&mut noise, d, d, device)?,
                ln2: LayerNorm::new(d, 1e-5, device)?,
                ff1: linear(&mut noise, d, cfg.ff, device)?,
                ff2: linear(&mut noise, cfg.ff, d, device)?,
            });
        }
        Ok(Self {
            embed: linear(&mut noise, cfg.state_dim, d, device)?,
            mask_token: Var::from_tensor(&(noise.randn(d, DType::F32, device)? * 0.02)?)?,
            pos: sinusoidal_positions(cfg.window, d, device)?,
            blocks,
            ln_f: LayerNorm::new(d, 1e-5, device)?,
            head1: linear(&mut noise, d, d, device)?,
            head2: linear(&mut noise, d, cfg.state_dim, device)?,
            proj: Projection::new(&mut noise, d, cfg.d_g, device)?,
            cfg,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &MsaeConfig {
        &self.cfg
    }

    /// One encoder layer's sizes (LayerNorm epsilon 10⁻⁵, as PyTorch's).
    fn layer_dims(&self) -> girl_nn::encoder::EncoderDims {
        girl_nn::encoder::EncoderDims {
            d: self.cfg.d_model,
            ff: self.cfg.ff,
            heads: self.cfg.heads,
            eps: 1e-5,
        }
    }

    fn check(&self, window: &Tensor, valid: Option<&Tensor>) -> Result<Tensor> {
        let (w, ds) = (self.cfg.window, self.cfg.state_dim);
        let dims = window.dims();
        if dims.len() != 3 || dims[1] != w || dims[2] != ds || dims[0] == 0 {
            return Err(girl_traits::Error::shape(
                "MSAE window",
                format!("[N ≥ 1, {w}, {ds}]"),
                dims,
            )
            .into());
        }
        let valid = match valid {
            Some(v) => {
                if v.dims() != [dims[0], w] {
                    return Err(girl_traits::Error::shape(
                        "MSAE window_mask",
                        [dims[0], w],
                        v.dims(),
                    )
                    .into());
                }
                v.to_dtype(DType::F32)?
            }
            None => Tensor::ones((dims[0], w), DType::F32, window.device())?,
        };
        let real = valid.sum(1)?.min(0)?.to_scalar::<f32>()?;
        if real < 1.0 {
            return Err(GroundingError::invalid(
                "MSAE window_mask",
                "a window has no real state",
            ));
        }
        Ok(valid)
    }

    /// Encoder outputs `[N, W, d_model]` for windows with `valid` `[N, W]` and an optional
    /// temporal mask `[N, W]` (1 = replaced by the mask token).
    fn encode(&self, window: &Tensor, valid: &Tensor, mask: Option<&Tensor>) -> Result<Tensor> {
        let d = self.cfg.d_model;
        let x = window
            .to_dtype(DType::F32)?
            .broadcast_mul(&valid.unsqueeze(2)?)?;
        let mut x = self.embed.fwd(&x)?;
        if let Some(m) = mask {
            let m = m.unsqueeze(2)?;
            let keep = (1.0 - &m)?;
            x = (x.broadcast_mul(&keep)?
                + m.broadcast_mul(&self.mask_token.as_tensor().reshape((1, 1, d))?)?)?;
        }
        x = x.broadcast_add(&self.pos.unsqueeze(0)?)?;
        // Additive key-padding bias [N, W]: 0 for real states, −1e9 for padding.
        let bias = ((valid - 1.0)? * 1e9)?;
        for b in &self.blocks {
            // one op on the CPU, the layer's composition elsewhere (girl_nn::encoder)
            x = girl_nn::encoder::encoder_layer(&x, &b.params()?, &bias, self.layer_dims())?;
        }
        self.ln_f.forward(&x)
    }

    /// `c̃ ∈ R^{d_model}` per window: the mean of the encoder outputs over real positions.
    pub fn embed(&self, window: &Tensor, valid: Option<&Tensor>) -> Result<Tensor> {
        let valid = self.check(window, valid)?;
        let h = self.encode(window, &valid, None)?;
        mean_over_real(&h, &valid)
    }

    /// Draws the Bernoulli(mask_rate) temporal mask `[N, W]`, restricted to real positions.
    pub fn draw_mask(&self, valid: &Tensor, noise: &mut Noise) -> Result<Tensor> {
        let u = noise.rand(valid.dims(), DType::F32, valid.device())?;
        Ok((u.lt(self.cfg.mask_rate)?.to_dtype(DType::F32)? * valid)?)
    }

    /// eq:msae in one encoder pass: the temporal mask `m` drawn once, c̃ `[N, d_model]` the mean
    /// of the masked windows' encoder outputs over real positions, and the masked
    /// reconstruction loss read off the same outputs.
    pub fn embed_and_loss(
        &self,
        window: &Tensor,
        valid: Option<&Tensor>,
        noise: &mut Noise,
    ) -> Result<(Tensor, MsaeLoss)> {
        let valid = self.check(window, valid)?;
        let mask = self.draw_mask(&valid, noise)?;
        let h = self.encode(window, &valid, Some(&mask))?;
        let c = mean_over_real(&h, &valid)?;
        let loss = self.reconstruction(&h, window, &valid, mask)?;
        Ok((c, loss))
    }

    /// The masked L2 loss of the reconstruction head on encoder outputs `h` of `window`.
    fn reconstruction(
        &self,
        h: &Tensor,
        window: &Tensor,
        valid: &Tensor,
        mask: Tensor,
    ) -> Result<MsaeLoss> {
        let recon = self.head2.fwd(&girl_nn::gelu::gelu(&self.head1.fwd(h)?)?)?;
        let target = window
            .to_dtype(DType::F32)?
            .broadcast_mul(&valid.unsqueeze(2)?)?;
        let loss = masked_l2(&recon, &target, &mask)?;
        let masked = mask.sum_all()?.to_scalar::<f32>()? as usize;
        Ok(MsaeLoss { loss, mask, masked })
    }

    /// The masked-reconstruction loss for a batch of windows (eq:msae's training objective).
    pub fn loss(
        &self,
        window: &Tensor,
        valid: Option<&Tensor>,
        noise: &mut Noise,
    ) -> Result<MsaeLoss> {
        let valid = self.check(window, valid)?;
        let mask = self.draw_mask(&valid, noise)?;
        self.loss_with_mask(window, &valid, &mask)
    }

    /// The loss for a given temporal mask `[N, W]` (only masked real positions count).
    pub fn loss_with_mask(
        &self,
        window: &Tensor,
        valid: &Tensor,
        mask: &Tensor,
    ) -> Result<MsaeLoss> {
        let valid = self.check(window, Some(valid))?;
        let mask = (mask.to_dtype(DType::F32)? * &valid)?;
        let h = self.encode(window, &valid, Some(&mask))?;
        self.reconstruction(&h, window, &valid, mask)
    }

    /// The encoder and reconstruction-head variables (what pretraining trains).
    pub fn encoder_vars(&self) -> Vec<Var> {
        self.named_vars()
            .into_iter()
            .filter(|(n, _)| !n.starts_with("msae.out."))
            .map(|(_, v)| v)
            .collect()
    }

    /// Every trainable variable by name, for checkpoints.
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        let mut v = self.embed.named("msae.embed");
        v.push(("msae.mask_token".into(), self.mask_token.clone()));
        for (i, b) in self.blocks.iter().enumerate() {
            let p = format!("msae.layer.{i}");
            v.extend(b.ln1.named(&format!("{p}.ln1")));
            v.extend(b.qkv.named(&format!("{p}.qkv")));
            v.extend(b.out.named(&format!("{p}.out")));
            v.extend(b.ln2.named(&format!("{p}.ln2")));
            v.extend(b.ff1.named(&format!("{p}.ff1")));
            v.extend(b.ff2.named(&format!("{p}.ff2")));
        }
        v.extend(self.ln_f.named("msae.ln_f"));
        v.extend(self.head1.named("msae.head1"));
        v.extend(self.head2.named("msae.head2"));
        v.extend(self.proj.named("msae.out"));
        v
    }

    /// Pretrains the encoder and head on `data` (random-policy windows) with Adam, drawing
    /// minibatches and masks from `noise`.
    pub fn pretrain(
        &self,
        data: &WindowDataset,
        cfg: &PretrainConfig,
        noise: &mut Noise,
    ) -> Result<PretrainReport> {
        if data.is_empty() {
            return Err(GroundingError::invalid("WindowDataset", "no windows"));
        }
        let params = ParamsAdamW {
            lr: cfg.lr,
            weight_decay: 0.0,
            ..ParamsAdamW::default()
        };
        let mut opt = AdamW::new(self.encoder_vars(), params)?;
        let m = data.len();
        let mut losses = Vec::new();
        let mut acc = 0f64;
        for step in 0..cfg.steps {
            let idx: Vec<u32> = (0..cfg.batch)
                .map(|_| rand::Rng::random_range(noise.rng(), 0..m as u32))
                .collect();
            let idx = Tensor::new(idx.as_slice(), data.windows.device())?;
            let w = data.windows.index_select(&idx, 0)?;
            let v = data.valid.index_select(&idx, 0)?;
            let l = self.loss(&w, Some(&v), noise)?;
            let value = f64::from(l.loss.to_scalar::<f32>()?);
            girl_traits::ensure_finite("MSAE pretraining loss", value)?;
            opt.backward_step(&l.loss)?;
            acc += value;
            if (step + 1) % cfg.log_every == 0 {
                losses.push((acc / cfg.log_every as f64) as f32);
                acc = 0.0;
            }
        }
        Ok(PretrainReport {
            steps: cfg.steps,
            losses,
        })
    }
}

impl Grounder for MsaeGrounder {
    fn dim(&self) -> usize {
        self.cfg.d_g
    }

    fn input(&self) -> GrounderInput {
        GrounderInput::StateWindow {
            window: self.cfg.window,
        }
    }

    fn ground(&self, obs: &ObsBatch) -> girl_traits::Result<Tensor> {
        let w = obs.window.as_ref().ok_or_else(|| {
            girl_traits::Error::invalid("ObsBatch.window", "the MSAE grounder needs state windows")
        })?;
        let c = self.embed(w, obs.window_mask.as_ref())?;
        Ok(self.proj.forward(&c)?)
    }

    fn vars(&self) -> Vec<Var> {
        self.named_vars().into_iter().map(|(_, v)| v).collect()
    }

    fn training(&self) -> Option<&dyn GrounderTraining> {
        Some(self)
    }

    fn training_mut(&mut self) -> Option<&mut dyn GrounderTraining> {
        Some(self)
    }
}

impl GrounderTraining for MsaeGrounder {
    /// The masked-reconstruction loss ([`MsaeGrounder::loss`]) for joint training.
    fn aux_loss(&self, obs: &ObsBatch, noise: &mut Noise) -> girl_traits::Result<Option<Tensor>> {
        let w = obs.window.as_ref().ok_or_else(|| {
            girl_traits::Error::invalid("ObsBatch.window", "the MSAE grounder needs state windows")
        })?;
        Ok(Some(self.loss(w, obs.window_mask.as_ref(), noise)?.loss))
    }

    /// With `masked_grounding`, c_t and the masked loss from one encoder pass
    /// ([`MsaeGrounder::embed_and_loss`]).
    fn ground_with_loss(
        &self,
        obs: &ObsBatch,
        noise: &mut Noise,
    ) -> girl_traits::Result<Option<(Tensor, Tensor)>> {
        if !self.cfg.masked_grounding {
            return Ok(None);
        }
        let w = obs.window.as_ref().ok_or_else(|| {
            girl_traits::Error::invalid("ObsBatch.window", "the MSAE grounder needs state windows")
        })?;
        let (c, l) = self.embed_and_loss(w, obs.window_mask.as_ref(), noise)?;
        Ok(Some((self.proj.forward(&c)?, l.loss)))
    }

    fn pretrain_on_episodes(
        &mut self,
        episodes: &[Vec<Vec<f32>>],
        steps: usize,
        noise: &mut Noise,
    ) -> girl_traits::Result<Option<Vec<f32>>> {
        if steps == 0 || episodes.iter().all(Vec::is_empty) {
            return Ok(None);
        }
        let data = WindowDataset::from_episodes(episodes, self.cfg.window, self.pos.device())?;
        let cfg = PretrainConfig {
            steps,
            log_every: (steps / 20).max(1),
            ..PretrainConfig::default()
        };
        Ok(Some(self.pretrain(&data, &cfg, noise)?.losses))
    }
}

#[cfg(test)]
mod tests;
