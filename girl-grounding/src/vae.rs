//! GIRL-VAE (sec:ablations): a task-trained convolutional VAE whose 768-dim posterior mean goes
//! through the same `W_proj` + LN as DINOv2's CLS token.
//!
//! Encoder: four `conv4×4/2` layers (`w, 2w, 4w, 8w` channels, ReLU) on `S×S` frames
//! (`S` divisible by 16), flattened to a linear layer giving mean and log-variance in
//! `R^{768}`. Decoder: linear to `8w × S/16 × S/16`, then four `upsample×2 → conv3×3` stages
//! back to the frame (ReLU between, linear output). Loss: the negative ELBO per frame,
//! `Σ_pixels (x̂ − x)² + β·KL(q(z|x) ‖ N(0, I))`. Grounding uses the mean (deterministic),
//! `c = LN(W_proj μ(o) + b_proj)`. Everything trains end to end.
//!
//! The width `w` sets the encoder's parameter count; [`VaeConfig::width_for_params`] picks the
//! width that matches a backbone (86.6 M for ViT-B/14 at 64×64 needs w ≈ 240).

use candle_core::{DType, Device, Tensor, Var};
use girl_traits::{Grounder, GrounderInput, GrounderTraining, Noise, ObsBatch};
use serde::{Deserialize, Serialize};

use crate::nn::{linear, param_count, Conv2d, Linear};
use crate::proj::Projection;
use crate::{GroundingError, Result};

/// How to build a [`VaeGrounder`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct VaeConfig {
    /// Base channel width `w`.
    pub width: usize,
    /// Frame side S (frames must be S×S, S divisible by 16).
    pub image_size: usize,
    /// Frame channels.
    pub channels: usize,
    /// Embedding (latent) dimension (768, as DINOv2-B's CLS).
    pub latent: usize,
    /// `d_g`.
    pub d_g: usize,
    /// Weight of the KL term.
    pub beta_kl: f64,
    /// Seed of the initialisation.
    pub seed: u64,
}

impl Default for VaeConfig {
    fn default() -> Self {
        Self::small()
    }
}

impl VaeConfig {
    /// The paper's GIRL-VAE: 64×64 frames, the encoder's parameters matched to DINOv2-B/14.
    pub fn paper() -> Self {
        let base = Self {
            width: 1,
            ..Self::small()
        };
        Self {
            width: base.width_for_params(crate::Dinov2Config::base().param_count()),
            ..base
        }
    }

    /// A small CPU preset (w = 16).
    pub fn small() -> Self {
        Self {
            width: 16,
            image_size: 64,
            channels: 3,
            latent: 768,
            d_g: 128,
            beta_kl: 1.0,
            seed: 0,
        }
    }

    /// Rejects nonsense.
    pub fn validate(&self) -> Result<()> {
        if self.width == 0 || self.latent == 0 || self.d_g == 0 || self.channels == 0 {
            return Err(GroundingError::invalid(
                "VaeConfig",
                "width, latent, channels and d_g must be positive",
            ));
        }
        if self.image_size == 0 || self.image_size % 16 != 0 {
            return Err(GroundingError::invalid(
                "VaeConfig.image_size",
                format!("{} is not a positive multiple of 16", self.image_size),
            ));
        }
        if !crate::nn::non_negative(self.beta_kl) {
            return Err(GroundingError::invalid("VaeConfig.beta_kl", "must be ≥ 0"));
        }
        Ok(())
    }

    /// Parameters of the encoder (convolutions and the mean/log-variance layer) at `width`.
    pub fn encoder_params(&self, width: usize) -> usize {
        let chans = [self.channels, width, 2 * width, 4 * width, 8 * width];
        let convs: usize = chans.windows(2).map(|c| c[0] * c[1] * 16 + c[1]).sum();
        let flat = 8 * width * (self.image_size / 16).pow(2);
        convs + flat * 2 * self.latent + 2 * self.latent
    }

    /// The smallest width whose encoder has at least `target` parameters.
    pub fn width_for_params(&self, target: usize) -> usize {
        let mut w = 1;
        while self.encoder_params(w) < target {
            w += 1;
        }
        w
    }

    /// Builds the grounder.
    pub fn build(&self, device: &Device) -> Result<VaeGrounder> {
        VaeGrounder::new(self.clone(), device)
    }
}

/// The terms of the VAE loss.
#[derive(Clone, Debug)]
pub struct VaeLoss {
    /// `recon + β·kl`, with a graph.
    pub total: Tensor,
    /// Mean over frames of the summed squared pixel error.
    pub recon: f64,
    /// Mean over frames of KL(q ‖ N(0, I)).
    pub kl: f64,
}

/// The GIRL-VAE grounder.
pub struct VaeGrounder {
    cfg: VaeConfig,
    enc: Vec<Conv2d>,
    enc_out: Linear,
    dec_in: Linear,
    dec: Vec<Conv2d>,
    proj: Projection,
}

impl std::fmt::Debug for VaeGrounder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VaeGrounder")
            .field("cfg", &self.cfg)
            .finish_non_exhaustive()
    }
}

impl VaeGrounder {
    /// A freshly initialised VAE.
    pub fn new(cfg: VaeConfig, device: &Device) -> Result<Self> {
        cfg.validate()?;
        let mut noise = Noise::new(cfg.seed);
        let w = cfg.width;
        let chans = [cfg.channels, w, 2 * w, 4 * w, 8 * w];
        let enc = chans
            .windows(2)
            .map(|c| Conv2d::new(&mut noise, c[0], c[1], 4, 2, 1, device))
            .collect::<Result<Vec<_>>>()?;
        let flat = 8 * w * (cfg.image_size / 16).pow(2);
        let enc_out = linear(&mut noise, flat, 2 * cfg.latent, device)?;
        let dec_in = linear(&mut noise, cfg.latent, flat, device)?;
        let dchans = [8 * w, 4 * w, 2 * w, w, cfg.channels];
        let dec = dchans
            .windows(2)
            .map(|c| Conv2d::new(&mut noise, c[0], c[1], 3, 1, 1, device))
            .collect::<Result<Vec<_>>>()?;
        let proj = Projection::new(&mut noise, cfg.latent, cfg.d_g, device)?;
        Ok(Self {
            cfg,
            enc,
            enc_out,
            dec_in,
            dec,
            proj,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &VaeConfig {
        &self.cfg
    }

    fn check(&self, pixels: &Tensor) -> Result<Tensor> {
        let s = self.cfg.image_size;
        let d = pixels.dims();
        if d.len() != 4 || d[0] == 0 || d[1] != self.cfg.channels || d[2] != s || d[3] != s {
            return Err(girl_traits::Error::shape(
                "VAE pixels",
                format!("[N ≥ 1, {}, {s}, {s}]", self.cfg.channels),
                d,
            )
            .into());
        }
        Ok(pixels.to_dtype(DType::F32)?)
    }

    /// The posterior's mean and log-variance, `[N, latent]` each.
    pub fn encode(&self, pixels: &Tensor) -> Result<(Tensor, Tensor)> {
        let mut x = ((self.check(pixels)? * 2.0)? - 1.0)?;
        for c in &self.enc {
            x = c.forward(&x)?.relu()?;
        }
        let n = x.dim(0)?;
        let z = self.enc_out.fwd_ops(&x.reshape((n, ()))?)?;
        let l = self.cfg.latent;
        Ok((z.narrow(1, 0, l)?, z.narrow(1, l, l)?.clamp(-10f32, 10f32)?))
    }

    /// Frames reconstructed from latents `[N, latent]`.
    pub fn decode(&self, z: &Tensor) -> Result<Tensor> {
        let n = z.dim(0)?;
        let g = self.cfg.image_size / 16;
        let mut x = self
            .dec_in
            .fwd_ops(z)?
            .reshape((n, 8 * self.cfg.width, g, g))?;
        for (i, c) in self.dec.iter().enumerate() {
            let (_, _, h, w) = x.dims4()?;
            x = c.forward(&x.relu()?.upsample_nearest2d(2 * h, 2 * w)?)?;
            if i + 1 < self.dec.len() {
                x = x.relu()?;
            }
        }
        Ok(((x + 1.0)? * 0.5)?)
    }

    /// The negative ELBO of a batch of frames in `[0, 1]`.
    pub fn loss(&self, pixels: &Tensor, noise: &mut Noise) -> Result<VaeLoss> {
        let x = self.check(pixels)?;
        let (mu, logvar) = self.encode(&x)?;
        let eps = noise.randn(mu.dims(), DType::F32, mu.device())?;
        let z = (&mu + (&logvar * 0.5)?.exp()?.mul(&eps)?)?;
        let recon = (self.decode(&z)? - &x)?.sqr()?.sum((1, 2, 3))?.mean(0)?;
        let kl = ((mu.sqr()? + logvar.exp()? - &logvar)? - 1.0)?
            .sum(1)?
            .mean(0)?
            * 0.5;
        let kl = kl?;
        let total = (&recon + (&kl * self.cfg.beta_kl)?)?;
        Ok(VaeLoss {
            recon: f64::from(recon.to_scalar::<f32>()?),
            kl: f64::from(kl.to_scalar::<f32>()?),
            total,
        })
    }

    /// Every variable by name.
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        let mut v = Vec::new();
        for (i, c) in self.enc.iter().enumerate() {
            v.extend(c.named(&format!("vae.enc.{i}")));
        }
        v.extend(self.enc_out.named("vae.enc_out"));
        v.extend(self.dec_in.named("vae.dec_in"));
        for (i, c) in self.dec.iter().enumerate() {
            v.extend(c.named(&format!("vae.dec.{i}")));
        }
        v.extend(self.proj.named("vae"));
        v
    }

    /// Parameters of the encoder (what is compared with the DINOv2 backbone).
    pub fn encoder_param_count(&self) -> usize {
        let mut vars: Vec<Var> = self
            .enc
            .iter()
            .flat_map(|c| [c.weight.clone(), c.bias.clone()])
            .collect();
        vars.extend(self.enc_out.named("").into_iter().map(|(_, v)| v));
        param_count(&vars)
    }
}

impl Grounder for VaeGrounder {
    fn dim(&self) -> usize {
        self.cfg.d_g
    }

    fn input(&self) -> GrounderInput {
        GrounderInput::Pixels
    }

    fn ground(&self, obs: &ObsBatch) -> girl_traits::Result<Tensor> {
        let pixels = obs.pixels.as_ref().ok_or_else(|| {
            girl_traits::Error::invalid("ObsBatch.pixels", "the VAE grounder needs frames")
        })?;
        let (mu, _) = self.encode(pixels)?;
        Ok(self.proj.forward(&mu)?)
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

impl GrounderTraining for VaeGrounder {
    /// The negative ELBO ([`VaeGrounder::loss`]), trained end to end with the world model.
    fn aux_loss(&self, obs: &ObsBatch, noise: &mut Noise) -> girl_traits::Result<Option<Tensor>> {
        let pixels = obs.pixels.as_ref().ok_or_else(|| {
            girl_traits::Error::invalid("ObsBatch.pixels", "the VAE grounder needs frames")
        })?;
        Ok(Some(self.loss(pixels, noise)?.total))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn width_matches_the_backbone_budget() {
        let paper = VaeConfig::paper();
        let target = crate::Dinov2Config::base().param_count();
        let p = paper.encoder_params(paper.width);
        assert!(
            p >= target && paper.encoder_params(paper.width - 1) < target,
            "w = {}, {p} vs {target}",
            paper.width
        );
        let small = VaeConfig::small().build(&Device::Cpu).unwrap();
        assert_eq!(
            small.encoder_param_count(),
            VaeConfig::small().encoder_params(16)
        );
    }
}
