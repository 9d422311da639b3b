//! The drift `Δ = (1/K) Σ_k KL(q ‖ p_k)` per position (girl_traits::drift) as one fused CPU op
//! with its own backward pass, for the loss's two KL-balancing halves.
//!
//! In candle ops each KL is about a dozen broadcasting element-wise ops over `[K, N, d]`, and
//! the balanced loss takes it twice; here it is one pass forward and one backward. Per member
//! and dimension, with `δ = μ_q − μ_p`:
//! `KL = ln σ_p − ln σ_q + (σ_q² + δ²)/(2σ_p²) − ½`,
//! `∂/∂μ_q = δ/σ_p²`, `∂/∂σ_q = σ_q/σ_p² − 1/σ_q`, `∂/∂μ_p = −δ/σ_p²`,
//! `∂/∂σ_p = 1/σ_p − (σ_q² + δ²)/σ_p³`.
//! The unit test checks values and gradients against girl_traits' `drift`.

use candle_core::{CpuStorage, CustomOp2, Layout, Shape, Tensor};

use girl_nn::cpu::{data, slice};

/// `q` `[N, 2d]` (`[μ | σ]`) × members `[K, N, 2d]` → `[N]`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct MemberKl {
    pub k: usize,
    pub n: usize,
    pub d: usize,
}

impl CustomOp2 for MemberKl {
    fn name(&self) -> &'static str {
        "member-kl"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let MemberKl { k, n, d } = *self;
        let q = slice(s1, l1, "posterior", n * 2 * d)?;
        let p = slice(s2, l2, "prior members", k * n * 2 * d)?;
        let mut out = vec![0.0f32; n];
        let scale = 1.0 / k as f32;
        for m in 0..k {
            let pm = &p[m * n * 2 * d..(m + 1) * n * 2 * d];
            for ((o, qr), pr) in out
                .iter_mut()
                .zip(q.chunks_exact(2 * d))
                .zip(pm.chunks_exact(2 * d))
            {
                let mut acc = 0.0f32;
                for j in 0..d {
                    let (mq, sq, mp, sp) = (qr[j], qr[d + j], pr[j], pr[d + j]);
                    let delta = mq - mp;
                    acc += sp.ln() - sq.ln() + (sq * sq + delta * delta) / (2.0 * sp * sp) - 0.5;
                }
                *o += scale * acc;
            }
        }
        Ok((CpuStorage::F32(out), Shape::from(n)))
    }

    fn bwd(
        &self,
        q: &Tensor,
        p: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let MemberKl { k, n, d } = *self;
        let (q_d, p_d, g_d) = (data(q)?, data(p)?, data(grad)?);
        let (qv, pv, g) = (q_d.as_slice(), p_d.as_slice(), g_d.as_slice());
        if qv.len() != n * 2 * d || pv.len() != k * n * 2 * d || g.len() != n {
            candle_core::bail!("member KL: backward got tensors of the wrong size")
        }
        let (want_q, want_p) = (q.track_op(), p.track_op());
        let mut dq = vec![0.0f32; if want_q { n * 2 * d } else { 0 }];
        let mut dp = vec![0.0f32; if want_p { k * n * 2 * d } else { 0 }];
        let scale = 1.0 / k as f32;
        for m in 0..k {
            let pm = &pv[m * n * 2 * d..(m + 1) * n * 2 * d];
            for i in 0..n {
                let (qr, pr) = (
                    &qv[i * 2 * d..(i + 1) * 2 * d],
                    &pm[i * 2 * d..(i + 1) * 2 * d],
                );
                let gi = g[i] * scale;
                for j in 0..d {
                    let (mq, sq, mp, sp) = (qr[j], qr[d + j], pr[j], pr[d + j]);
                    let delta = mq - mp;
                    let inv_vp = 1.0 / (sp * sp);
                    if want_q {
                        dq[i * 2 * d + j] += gi * delta * inv_vp;
                        dq[i * 2 * d + d + j] += gi * (sq * inv_vp - 1.0 / sq);
                    }
                    if want_p {
                        let row = (m * n + i) * 2 * d;
                        dp[row + j] = -gi * delta * inv_vp;
                        dp[row + d + j] = gi * (1.0 / sp - (sq * sq + delta * delta) * inv_vp / sp);
                    }
                }
            }
        }
        drop((q_d, p_d, g_d));
        let dev = q.device();
        Ok((
            want_q
                .then(|| Tensor::from_vec(dq, (n, 2 * d), dev))
                .transpose()?,
            want_p
                .then(|| Tensor::from_vec(dp, (k, n, 2 * d), dev))
                .transpose()?,
        ))
    }
}

/// `(1/K) Σ_k KL(q ‖ p_k)` for `q` `[N, d]` and members `[K, N, d]`: the fused op on CPU,
/// girl_traits' `drift` elsewhere.
pub(crate) fn member_kl(
    q: &girl_traits::DiagGaussian,
    members: &girl_traits::DiagGaussian,
) -> crate::Result<Tensor> {
    let (qm, pm) = (q.mean(), members.mean());
    if girl_nn::runtime::fused_on(qm.device())
        && qm.rank() == 2
        && pm.rank() == 3
        && pm.dims()[1..] == *qm.dims()
    {
        let (n, d) = qm.dims2()?;
        let k = pm.dim(0)?;
        let qp = Tensor::cat(&[qm, q.std()], 1)?;
        let pp = Tensor::cat(&[pm, members.std()], 2)?;
        return Ok(qp.apply_op2(&pp, MemberKl { k, n, d })?);
    }
    Ok(girl_traits::drift(q, members)?)
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device, Var};
    use girl_traits::{DiagGaussian, Noise};

    use super::*;

    /// Values and gradients of all four inputs against girl_traits' `drift`, with either side
    /// detached as the KL-balanced loss does.
    #[test]
    fn fused_member_kl_matches_drift() {
        let dev = Device::Cpu;
        let mut noise = Noise::new(3);
        let (k, n, d) = (3, 11, 5);
        let var = |shape: &[usize], pos: bool, noise: &mut Noise| {
            let t = noise.randn(shape, DType::F32, &dev).unwrap();
            let t = if pos {
                (t.abs().unwrap() + 0.2).unwrap()
            } else {
                t
            };
            Var::from_tensor(&t).unwrap()
        };
        let (qm, qs) = (
            var(&[n, d], false, &mut noise),
            var(&[n, d], true, &mut noise),
        );
        let (pm, ps) = (
            var(&[k, n, d], false, &mut noise),
            var(&[k, n, d], true, &mut noise),
        );
        let w = noise.randn(n, DType::F32, &dev).unwrap();
        for detach_q in [false, true] {
            let q = DiagGaussian::new(qm.as_tensor().clone(), qs.as_tensor().clone()).unwrap();
            let q = if detach_q { q.detach() } else { q };
            let p = DiagGaussian::new(pm.as_tensor().clone(), ps.as_tensor().clone()).unwrap();
            let fused = member_kl(&q, &p).unwrap();
            let reference = girl_traits::drift(&q, &p).unwrap();
            let (a, b) = (
                fused.to_vec1::<f32>().unwrap(),
                reference.to_vec1::<f32>().unwrap(),
            );
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() < 1e-4 * (1.0 + y.abs()), "{x} vs {y}");
            }
            let gf = (&fused * &w)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            let go = (&reference * &w)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            for v in [&qm, &qs, &pm, &ps] {
                match (gf.get(v.as_tensor()), go.get(v.as_tensor())) {
                    (Some(a), Some(b)) => {
                        let err = (a - b).unwrap().abs().unwrap().flatten_all().unwrap();
                        let err = err.max(0).unwrap().to_scalar::<f32>().unwrap();
                        assert!(err < 1e-4, "gradient differs by {err}");
                    }
                    (None, None) => {}
                    (a, b) => panic!("fused {} vs reference {}", a.is_some(), b.is_some()),
                }
            }
            assert_eq!(gf.get(qm.as_tensor()).is_none(), detach_q);
        }
    }
}
