//! The gated ensemble prior `p_θk(z | h, c)`, k = 1..K (eq:prior, eq:gate), as one batched
//! computation: the first layers of all K base heads and of all K gates are one GEMM each
//! (stacked columns), the second layers one batched matmul over the member dimension.

use candle_core::{Tensor, D};
use girl_traits::{DiagGaussian, Prior};

use crate::error::{invalid, shape, Result};
use crate::model::std_from_raw;
use crate::params::PriorParams;
use crate::RssmConfig;
use girl_nn::DenseAct;

/// The K gated prior heads of a [`crate::Rssm`] (shares its weights).
///
/// Member k: `μ_k = μ⁰_k(h) + W_g,k σ(W_c,k c' + b_c,k)` with `μ⁰_k, σ_k` from a two-layer ELU MLP
/// of `h` (σ through `2·sigmoid(raw/2) + min_std`). The gate moves only the mean, as in
/// eq:gate; σ depends on `h` alone. `c'` is `c`, or `[c, e_task]` with a task embedding.
#[derive(Clone, Debug)]
pub struct EnsemblePrior {
    pub(crate) params: PriorParams,
    pub(crate) cfg: RssmConfig,
}

impl EnsemblePrior {
    /// Every member at `h` `[N, deter]` and `c'` `[N, cond_dim]`: a Gaussian `[K, N, stoch]`.
    pub fn members_at(&self, h: &Tensor, c: &Tensor) -> Result<DiagGaussian> {
        self.members_with(h, c, girl_nn::runtime::fused_on(h.device()))
    }

    /// [`EnsemblePrior::members_at`] with the members' second layers as one fused op
    /// ([`crate::fused::heads`], CPU) or as candle ops.
    pub(crate) fn members_with(&self, h: &Tensor, c: &Tensor, fused: bool) -> Result<DiagGaussian> {
        let cfg = &self.cfg;
        let (k, hid, d, dg) = (cfg.ensemble, cfg.hidden, cfg.stoch, cfg.d_g);
        if h.rank() != 2 || h.dim(1)? != cfg.deter {
            return Err(shape(
                "prior input h",
                format!("[N, {}]", cfg.deter),
                h.dims(),
            ));
        }
        if c.rank() != 2 || c.dim(1)? != cfg.cond_dim() {
            return Err(shape(
                "prior input c",
                format!("[N, {}]", cfg.cond_dim()),
                c.dims(),
            ));
        }
        let n = h.dim(0)?;
        if c.dim(0)? != n {
            return Err(shape(
                "prior inputs h and c",
                "the same N",
                (h.dims(), c.dims()),
            ));
        }
        let p = &self.params;
        if fused {
            let hidden = p.base1.fwd_act(h, DenseAct::Elu)?; // [N, K·hid]
            let gate = p.gate_c.fwd_act(c, DenseAct::Sigmoid)?; // [N, K·d_g]
            let weights = Tensor::cat(
                &[
                    p.base2_w.flatten_all()?,
                    p.base2_b.flatten_all()?,
                    p.gate_g.flatten_all()?,
                ],
                0,
            )?;
            let heads = crate::fused::heads::PriorHeads {
                dims: crate::fused::heads::HeadDims { n, k, hid, dg, d },
                min_std: cfg.min_std as f32,
            };
            let out = hidden.apply_op3(&gate, &weights, heads)?; // [K, N, 2d]
            return Ok(DiagGaussian::new(
                out.narrow(D::Minus1, 0, d)?,
                out.narrow(D::Minus1, d, d)?,
            )?);
        }
        // [N, K·hid] → [K, N, hid]
        let hidden = p
            .base1
            .fwd_act(h, DenseAct::Elu)?
            .reshape((n, k, hid))?
            .transpose(0, 1)?
            .contiguous()?;
        let raw = hidden.matmul(&p.base2_w)?.broadcast_add(&p.base2_b)?; // [K, N, 2d]
        let gate = p
            .gate_c
            .fwd_act(c, DenseAct::Sigmoid)?
            .reshape((n, k, dg))?
            .transpose(0, 1)?
            .contiguous()?;
        let residual = gate.matmul(&p.gate_g)?; // [K, N, d]
        let mean = (raw.narrow(D::Minus1, 0, d)? + residual)?;
        let std = std_from_raw(&raw.narrow(D::Minus1, d, d)?, cfg.min_std)?;
        Ok(DiagGaussian::new(mean, std)?)
    }

    /// Row i's member `pick[i]` alone at `h` `[N, deter]` and `c'` `[N, cond_dim]`: its mean and
    /// std `[N, stoch]`, the values of [`EnsemblePrior::members_at`] at `(pick[i], i)` (to float
    /// rounding). The rows are grouped by member and each group runs through its own head, so a
    /// backward pass through the result touches one head per row, not K: imagination draws its
    /// latent this way and reads the K members for EIG without a graph.
    pub fn chosen(&self, h: &Tensor, c: &Tensor, pick: &[usize]) -> Result<(Tensor, Tensor)> {
        let cfg = &self.cfg;
        let (k, hid, d, dg) = (cfg.ensemble, cfg.hidden, cfg.stoch, cfg.d_g);
        let n = h.dim(0)?;
        if pick.len() != n || c.dim(0)? != n {
            return Err(shape(
                "chosen members: h, c and pick",
                format!("{n} rows each"),
                (h.dims(), c.dims(), pick.len()),
            ));
        }
        if let Some(&bad) = pick.iter().find(|&&j| j >= k) {
            return Err(invalid(
                "chosen member",
                format!("member {bad} of an ensemble of {k}"),
            ));
        }
        let p = &self.params;
        let dev = h.device();
        let head = |j: usize, h: &Tensor, c: &Tensor| -> Result<(Tensor, Tensor)> {
            let narrow =
                |l: &girl_nn::Linear, at: usize, width: usize| -> Result<girl_nn::Linear> {
                    Ok(girl_nn::Linear::new(
                        l.w.narrow(1, at, width)?.contiguous()?,
                        l.b.as_ref()
                            .map(|b| b.narrow(0, at, width).and_then(|b| b.contiguous()))
                            .transpose()?,
                    )?)
                };
            let hidden = narrow(&p.base1, j * hid, hid)?.fwd_act(h, DenseAct::Elu)?;
            let raw = hidden
                .matmul(&p.base2_w.get(j)?)?
                .broadcast_add(&p.base2_b.get(j)?)?; // [n, 2d]
            let gate = narrow(&p.gate_c, j * dg, dg)?.fwd_act(c, DenseAct::Sigmoid)?;
            let mean = (raw.narrow(D::Minus1, 0, d)? + gate.matmul(&p.gate_g.get(j)?)?)?;
            let std = std_from_raw(&raw.narrow(D::Minus1, d, d)?, cfg.min_std)?;
            Ok((mean, std))
        };
        if pick.iter().all(|&j| j == pick[0]) {
            return head(pick[0], h, c);
        }
        let (mut means, mut stds, mut order) = (vec![], vec![], Vec::with_capacity(n));
        for j in 0..k {
            let rows: Vec<u32> = (0..n as u32).filter(|&i| pick[i as usize] == j).collect();
            if rows.is_empty() {
                continue;
            }
            order.extend_from_slice(&rows);
            let len = rows.len();
            let idx = Tensor::from_vec(rows, len, dev)?;
            let (m, s) = head(j, &h.index_select(&idx, 0)?, &c.index_select(&idx, 0)?)?;
            means.push(m);
            stds.push(s);
        }
        // row i of the result is row `back[i]` of the grouped rows
        let mut back = vec![0u32; n];
        for (at, &i) in order.iter().enumerate() {
            back[i as usize] = at as u32;
        }
        let back = Tensor::from_vec(back, n, dev)?;
        Ok((
            Tensor::cat(&means, 0)?.index_select(&back, 0)?,
            Tensor::cat(&stds, 0)?.index_select(&back, 0)?,
        ))
    }

    /// The matmul FLOPs of one evaluation at N positions.
    pub fn flops(&self, n: usize) -> f64 {
        let c = &self.cfg;
        let k = c.ensemble as f64;
        let n = n as f64;
        2.0 * n * (c.deter * c.ensemble * c.hidden) as f64
            + 2.0 * k * n * (c.hidden * 2 * c.stoch) as f64
            + 2.0 * n * (c.cond_dim() * c.ensemble * c.d_g) as f64
            + 2.0 * k * n * (c.d_g * c.stoch) as f64
    }
}

impl Prior for EnsemblePrior {
    fn ensemble_size(&self) -> usize {
        self.cfg.ensemble
    }

    fn latent_dim(&self) -> usize {
        self.cfg.stoch
    }

    /// `c` is the conditioning vector `c'` (`[N, d_g + tasks]`).
    fn members(&self, h: &Tensor, c: &Tensor) -> girl_traits::Result<DiagGaussian> {
        Ok(self.members_at(h, c)?)
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device, Tensor, Var};
    use girl_traits::Noise;

    use crate::{ObsConfig, Rssm, RssmConfig};

    use girl_nn::cpu::max_rel_diff as max_rel;

    /// The fused heads and the candle-op heads give the same members and the same gradients
    /// for h, c and every prior variable.
    #[test]
    fn fused_heads_match_the_candle_ops() {
        let dev = Device::Cpu;
        let mut cfg = RssmConfig::small(ObsConfig::state(3), 2);
        cfg.ensemble = 3;
        let model = Rssm::new(cfg.clone(), &dev, 1).unwrap();
        let mut noise = Noise::new(2);
        let n = 37;
        let h = Var::from_tensor(&noise.randn((n, cfg.deter), DType::F32, &dev).unwrap()).unwrap();
        let c =
            Var::from_tensor(&noise.randn((n, cfg.cond_dim()), DType::F32, &dev).unwrap()).unwrap();
        let rm = noise
            .randn((cfg.ensemble, n, cfg.stoch), DType::F32, &dev)
            .unwrap();
        let rs = noise
            .randn((cfg.ensemble, n, cfg.stoch), DType::F32, &dev)
            .unwrap();
        let prior = model.prior();
        let run = |fused: bool| {
            let m = prior
                .members_with(h.as_tensor(), c.as_tensor(), fused)
                .unwrap();
            let loss = ((m.mean() * &rm).unwrap().sum_all().unwrap()
                + (m.std() * &rs).unwrap().sum_all().unwrap())
            .unwrap();
            (m, loss.backward().unwrap())
        };
        let ((mf, gf), (mo, go)) = (run(true), run(false));
        let out = max_rel(mf.mean(), mo.mean()).max(max_rel(mf.std(), mo.std()));
        assert!(out < 1e-5, "outputs differ: {out}");
        let mut worst = 0.0f32;
        let mut checked = 0;
        for (name, var) in model.vars().iter().filter(|(n, _)| n.starts_with("prior.")) {
            let (a, b) = (
                gf.get(var.as_tensor()).unwrap(),
                go.get(var.as_tensor()).unwrap(),
            );
            let e = max_rel(a, b);
            worst = worst.max(e);
            assert!(e < 1e-4, "gradient of {name}: {e}");
            checked += 1;
        }
        assert!(checked >= 6, "{checked}");
        for v in [&h, &c] {
            let e = max_rel(
                gf.get(v.as_tensor()).unwrap(),
                go.get(v.as_tensor()).unwrap(),
            );
            worst = worst.max(e);
            assert!(e < 1e-4, "input gradient: {e}");
        }
        eprintln!(
            "prior heads parity [{}]: outputs {out:.1e} (< 1e-5), gradients {worst:.1e} (< 1e-4)",
            girl_nn::simd::kernel()
        );
    }

    /// Each row's chosen member alone gives the values and gradients of the masked mixture over
    /// all K members (the draw imagination made before `chosen`).
    #[test]
    fn chosen_members_match_the_masked_ensemble() {
        let dev = Device::Cpu;
        let mut cfg = RssmConfig::small(ObsConfig::state(3), 2);
        cfg.ensemble = 4;
        let model = Rssm::new(cfg.clone(), &dev, 5).unwrap();
        let mut noise = Noise::new(6);
        let (n, k, d) = (41, cfg.ensemble, cfg.stoch);
        let h = Var::from_tensor(&noise.randn((n, cfg.deter), DType::F32, &dev).unwrap()).unwrap();
        let c =
            Var::from_tensor(&noise.randn((n, cfg.cond_dim()), DType::F32, &dev).unwrap()).unwrap();
        let rm = noise.randn((n, d), DType::F32, &dev).unwrap();
        let rs = noise.randn((n, d), DType::F32, &dev).unwrap();
        let pick: Vec<usize> = (0..n).map(|i| (i * 7 + i / 3) % k).collect();
        assert!((0..k).all(|j| pick.contains(&j)));
        let prior = model.prior();
        let loss = |m: &Tensor, s: &Tensor| {
            ((m * &rm).unwrap().sum_all().unwrap() + (s * &rs).unwrap().sum_all().unwrap()).unwrap()
        };
        let (cm, cs) = prior.chosen(h.as_tensor(), c.as_tensor(), &pick).unwrap();
        let gc = loss(&cm, &cs).backward().unwrap();
        let mut mask = vec![0f32; k * n];
        for (i, &j) in pick.iter().enumerate() {
            mask[j * n + i] = 1.0;
        }
        let mask = Tensor::from_vec(mask, (k, n, 1), &dev).unwrap();
        let all = prior.members_at(h.as_tensor(), c.as_tensor()).unwrap();
        let mm = all.mean().broadcast_mul(&mask).unwrap().sum(0).unwrap();
        let ms = all.std().broadcast_mul(&mask).unwrap().sum(0).unwrap();
        let gm = loss(&mm, &ms).backward().unwrap();
        let out = max_rel(&cm, &mm).max(max_rel(&cs, &ms));
        assert!(out < 1e-5, "outputs differ: {out}");
        let mut worst = 0.0f32;
        let vars = model.vars();
        let tracked = vars
            .iter()
            .filter(|(n, _)| n.starts_with("prior."))
            .map(|(_, v)| v);
        for v in tracked.chain([&h, &c]) {
            let e = max_rel(
                gc.get(v.as_tensor()).unwrap(),
                gm.get(v.as_tensor()).unwrap(),
            );
            worst = worst.max(e);
            assert!(e < 1e-4, "gradient differs: {e}");
        }
        // one member for every row: the one-group path
        let (om, _) = prior
            .chosen(h.as_tensor(), c.as_tensor(), &vec![2; n])
            .unwrap();
        assert!(max_rel(&om, &all.mean().get(2).unwrap()) < 1e-5);
        assert!(prior
            .chosen(h.as_tensor(), c.as_tensor(), &vec![k; n])
            .is_err());
        assert!(prior
            .chosen(h.as_tensor(), c.as_tensor(), &pick[1..])
            .is_err());
        eprintln!(
            "chosen members parity [{}]: outputs {out:.1e} (< 1e-5), gradients {worst:.1e} (< 1e-4)",
            girl_nn::simd::kernel()
        );
    }
}
