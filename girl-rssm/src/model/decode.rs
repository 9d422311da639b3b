//! The decoders and heads read from the model state `[h, z]`: reconstruction NLL, pixel and
//! state decoders, reward and continue heads, the semantic head Ψ(h) and the projector f_ψ(z).

use candle_core::{DType, Tensor};
use candle_nn::ops::sigmoid;
use girl_nn::conv::conv_transpose2d_nhwc_act;
use girl_nn::DenseAct;

use super::{Observations, Rssm};
use crate::error::Result;

impl Rssm {
    /// The observation decoders' reconstruction NLL `½‖ô − o‖²` per position, `[B·T]`.
    pub(crate) fn recon_nll(&self, feat: &Tensor, obs: &Observations) -> Result<Tensor> {
        let n = feat.dim(0)?;
        let p = &self.params;
        let mut total = Tensor::zeros(n, DType::F32, &self.device)?;
        if let (Some(dec), Some(s)) = (&p.dec_state, &obs.state) {
            let target = s.reshape((n, s.dim(2)?))?;
            let err = (dec.fwd(feat)? - target)?.sqr()?.sum(1)?;
            total = (total + (err * 0.5)?)?;
        }
        if let (Some(dec), Some(x)) = (&p.dec_cnn, &obs.pixels) {
            let target = self.pixels_nhwc(x)?;
            let img = self.decode_pixels_nhwc(dec, feat)?;
            let err = (img - target)?.sqr()?.reshape((n, ()))?.sum(1)?;
            total = (total + (err * 0.5)?)?;
        }
        Ok(total)
    }

    fn decode_pixels_nhwc(&self, dec: &crate::params::CnnDecoder, feat: &Tensor) -> Result<Tensor> {
        let n = feat.dim(0)?;
        let side = self.cfg.obs.pixels.map(|p| p.size / 8).unwrap_or(1);
        let top = 4 * self.cfg.cnn_depth;
        let hidden = dec.mlp.l1.fwd_act(feat, DenseAct::Elu)?;
        let mut y = dec
            .mlp
            .l2
            .fwd_act(&hidden, DenseAct::Elu)?
            .reshape((n, side, side, top))?;
        for (i, conv) in dec.convs.iter().enumerate() {
            let act = if i + 1 < dec.convs.len() {
                DenseAct::Elu
            } else {
                DenseAct::Identity
            };
            y = conv_transpose2d_nhwc_act(&y, &conv.w, &conv.b, 2, 1, act)?;
        }
        Ok(y)
    }

    /// Decoded frames for features `[N, deter + stoch]`: `[N, C, H, W]` in `[0, 1]` scale
    /// (unclipped), or `None` without pixel observations.
    pub fn decode_pixels(&self, feat: &Tensor) -> Result<Option<Tensor>> {
        match &self.params.dec_cnn {
            Some(dec) => Ok(Some(
                self.decode_pixels_nhwc(dec, feat)?
                    .affine(1.0, 0.5)?
                    .permute((0, 3, 1, 2))?
                    .contiguous()?,
            )),
            None => Ok(None),
        }
    }

    /// Decoded state vectors `[N, d_s]`, or `None` without state observations.
    pub fn decode_state(&self, feat: &Tensor) -> Result<Option<Tensor>> {
        match &self.params.dec_state {
            Some(dec) => Ok(Some(dec.fwd(feat)?)),
            None => Ok(None),
        }
    }

    /// The predicted reward for features `[N, deter + stoch]`, `[N]`.
    pub fn reward(&self, feat: &Tensor) -> Result<Tensor> {
        Ok(self.params.reward.fwd(feat)?.squeeze(1)?)
    }

    /// The predicted probability that the episode continues, `[N]`.
    pub fn continue_prob(&self, feat: &Tensor) -> Result<Tensor> {
        Ok(sigmoid(&self.continue_logit(feat)?)?)
    }

    pub(crate) fn continue_logit(&self, feat: &Tensor) -> Result<Tensor> {
        Ok(self.params.cont.fwd(feat)?.squeeze(1)?)
    }

    /// The semantic head `ĉ = Ψ(h)`, `[N, d_g]`.
    pub fn semantic(&self, h: &Tensor) -> Result<Tensor> {
        self.params.semantic.fwd(h)
    }

    /// The projector `f_ψ(z)`, `[N, d_g]`.
    pub fn project(&self, z: &Tensor) -> Result<Tensor> {
        self.params.projector.fwd(z)
    }
}
