//! FLOP counts of the matmuls and convolutions of one forward pass, for the benchmark's share of
//! peak. Element-wise ops are not counted; a train step counts as 3× the forward (the backward of
//! a matmul is two matmuls of the same size).

use crate::RssmConfig;

fn mlp(rows: f64, dims: [usize; 3]) -> f64 {
    2.0 * rows * (dims[0] * dims[1] + dims[1] * dims[2]) as f64
}

/// Matmul/conv FLOPs of the loss's forward pass on B sequences of T steps.
pub fn forward_flops(c: &RssmConfig, b: usize, t: usize) -> f64 {
    let n = (b * t) as f64;
    let (h, d, hid) = (c.deter, c.stoch, c.hidden);
    let feat = c.feat_dim();
    let mut f = 0.0;
    if let Some(ds) = c.obs.state_dim {
        f += mlp(n, [ds, hid, c.embed]) + mlp(n, [feat, hid, ds]);
    }
    if let Some(p) = c.obs.pixels {
        let ch = [p.channels, c.cnn_depth, 2 * c.cnn_depth, 4 * c.cnn_depth];
        let mut side = p.size;
        for i in 0..3 {
            side /= 2;
            // a conv and its mirrored transposed conv do the same multiply-adds
            f += 2.0 * 2.0 * n * (side * side * 16 * ch[i] * ch[i + 1]) as f64;
        }
        let flat = ch[3] * side * side;
        f += mlp(n, [flat, hid, c.embed]) + mlp(n, [feat, hid, flat]);
    }
    f += 2.0 * n * (c.embed_dim() * hid) as f64; // posterior's embedding part
    f += 2.0 * n * ((d + c.action_dim + h) * 3 * h) as f64; // GRU
    f += 2.0 * n * (h * hid + hid * 2 * d) as f64; // posterior's recurrent part
    let k = c.ensemble as f64;
    f += 2.0 * n * (h * c.ensemble * hid) as f64 + 2.0 * k * n * (hid * 2 * d) as f64;
    f += 2.0 * n * (c.cond_dim() * c.ensemble * c.d_g) as f64 + 2.0 * k * n * (c.d_g * d) as f64;
    f += 2.0 * mlp(n, [feat, hid, 1]); // reward, continue
    f += mlp(n, [h, hid, c.d_g]) + mlp(n, [d, c.projector_hidden, c.d_g]);
    f
}

/// FLOPs of one train step (forward + backward ≈ 3× forward).
pub fn train_step_flops(c: &RssmConfig, b: usize, t: usize) -> f64 {
    3.0 * forward_flops(c, b, t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ObsConfig;

    #[test]
    fn pixel_cnn_count_is_the_direct_formula() {
        // sec:flops writes 2·(32·4²·3)·32² + 2·(64·4²·32)·16² + 2·(128·4²·64)·8² and calls it
        // ≈ 29.4 MFLOPs; the terms add up to ≈ 36.7 MFLOPs per image for the encoder CNN.
        let enc: f64 = 2.0 * (32.0 * 16.0 * 3.0) * 1024.0
            + 2.0 * (64.0 * 16.0 * 32.0) * 256.0
            + 2.0 * (128.0 * 16.0 * 64.0) * 64.0;
        assert!((enc / 1e6 - 36.7).abs() < 0.1);
        let pix = RssmConfig::paper(ObsConfig::pixels(64), 4);
        let mut state_only = pix.clone();
        state_only.obs = ObsConfig::state(1);
        let flat = 128.0 * 64.0;
        let mlps = 2.0 * (flat * 512.0 + 512.0 * 512.0) + 2.0 * (544.0 * 512.0 + 512.0 * flat);
        let state_mlps = 2.0 * (512.0 + 512.0 * 512.0) + 2.0 * (544.0 * 512.0 + 512.0);
        let posterior_embed_same = 0.0;
        let diff = forward_flops(&pix, 1, 1) - forward_flops(&state_only, 1, 1);
        assert!(
            (diff - (2.0 * enc + mlps - state_mlps + posterior_embed_same)).abs() < 1.0,
            "{diff}"
        );
    }
}
