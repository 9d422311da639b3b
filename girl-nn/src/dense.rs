//! A dense layer `y = act(x·W + b)` as one fused CPU op with its own backward pass.
//!
//! With candle ops a layer is three graph nodes (matmul, broadcast bias add, activation), and
//! the backward pass of each allocates, zero-fills and adds a gradient buffer of the layer's
//! full output size; the bias gradient is a strided column reduction and the ELU's backward
//! alone is half a dozen element-wise ops. Here the forward pass is one GEMM accumulating onto
//! the bias rows and one activation pass; the backward pass one pass for `dy ⊙ act′(y)` (read
//! from the output, nothing else is kept), two GEMMs and a column sum. The unit tests check
//! values and gradients against the candle-op layer. Other devices use candle's ops.

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Shape, Tensor};
use rayon::prelude::*;

use crate::cpu::{data, elu, elu_slope, rows_per_task, sigmoid, slice};
use crate::gemm::{gemm, gemm_new, MatRef as Mat, Mode, Threads};
use crate::simd_fn;

/// The activation a [`Dense`] layer applies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DenseAct {
    /// None (a linear layer).
    Identity,
    /// ELU with α = 1.
    Elu,
    /// ReLU.
    Relu,
    /// The logistic sigmoid.
    Sigmoid,
}

simd_fn! {
    /// `v ← act(v)`.
    fn activate(act: DenseAct, v: &mut [f32]) {
        match act {
            DenseAct::Identity => {}
            DenseAct::Elu => v.iter_mut().for_each(|x| *x = elu(*x)),
            DenseAct::Relu => v.iter_mut().for_each(|x| *x = x.max(0.0)),
            DenseAct::Sigmoid => v.iter_mut().for_each(|x| *x = sigmoid(*x)),
        }
    }
}

/// `g · act′`, with `act′` read from the layer's output `y`: the one place the slopes are
/// written, for [`slope_product`] and [`slopes`].
#[inline(always)]
fn slope(act: DenseAct, g: f32, y: f32) -> f32 {
    match act {
        DenseAct::Identity => g,
        DenseAct::Elu => g * elu_slope(y),
        DenseAct::Relu => {
            if y > 0.0 {
                g
            } else {
                0.0
            }
        }
        DenseAct::Sigmoid => g * (y * (1.0 - y)),
    }
}

simd_fn! {
    /// `d ← g ⊙ act′`, with `act′` read from the layer's output `y`.
    fn slope_product(act: DenseAct, d: &mut [f32], g: &[f32], y: &[f32]) {
        let it = d.iter_mut().zip(g.iter().zip(y));
        // one loop per activation, each calling `slope` with a constant (its match folds away
        // and the loop vectorises)
        match act {
            DenseAct::Identity => it.for_each(|(d, (&g, &y))| *d = slope(DenseAct::Identity, g, y)),
            DenseAct::Elu => it.for_each(|(d, (&g, &y))| *d = slope(DenseAct::Elu, g, y)),
            DenseAct::Relu => it.for_each(|(d, (&g, &y))| *d = slope(DenseAct::Relu, g, y)),
            DenseAct::Sigmoid => it.for_each(|(d, (&g, &y))| *d = slope(DenseAct::Sigmoid, g, y)),
        }
    }
}

/// Element-wise passes over at least this many values are split over rayon's threads.
const PAR_MIN: usize = 1 << 16;

/// `dy ⊙ act′(y)` into a new buffer, in blocks of [`PAR_MIN`] over rayon's threads (the values
/// of [`slope_product`], from the same [`slope`]: element-wise, without contraction, the same
/// bits on every kernel variant), written once rather than zeroed first.
fn slopes(act: DenseAct, g: &[f32], y: &[f32]) -> Vec<f32> {
    let mut out = Vec::new();
    g.par_iter()
        .zip(y)
        .with_min_len(PAR_MIN)
        .map(|(&g, &y)| slope(act, g, y))
        .collect_into_vec(&mut out);
    out
}

/// The column sums of a `[rows, c]` matrix from its row blocks' partial sums, each block given
/// as its values by `blocks` (which may compute them in the same pass).
fn col_sums_of_blocks<'a>(blocks: impl ParallelIterator<Item = &'a [f32]>, c: usize) -> Vec<f32> {
    blocks
        .map(|block| {
            let mut acc = vec![0.0f32; c];
            crate::cpu::col_sums(&mut acc, block);
            acc
        })
        .reduce(
            || vec![0.0f32; c],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(a, b)| *a += b);
                a
            },
        )
}

/// The fused layer: `x` `[N, in]` × `W` `[in, out]` (× `b` `[out]`) → `[N, out]`.
#[derive(Clone, Copy, Debug)]
pub struct Dense {
    /// The activation.
    pub act: DenseAct,
}

impl Dense {
    fn dims(
        &self,
        lx: &Layout,
        lw: &Layout,
        lb: Option<&Layout>,
    ) -> candle_core::Result<(usize, usize, usize)> {
        let (&[n, k], &[k2, m]) = (lx.dims(), lw.dims()) else {
            candle_core::bail!(
                "dense: expected x [N, in] and W [in, out], got {:?} and {:?}",
                lx.dims(),
                lw.dims()
            )
        };
        if k != k2 || lb.is_some_and(|l| l.dims() != [m]) {
            candle_core::bail!(
                "dense: x {:?}, W {:?} and b {:?} do not fit",
                lx.dims(),
                lw.dims(),
                lb.map(|l| l.dims())
            )
        }
        Ok((n, k, m))
    }

    fn forward(
        &self,
        x: &[f32],
        w: &[f32],
        b: Option<&[f32]>,
        (n, k, m): (usize, usize, usize),
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (xm, wm) = (Mat::dense(x, n, k), Mat::dense(w, k, m));
        // the bias rows, accumulated onto; without a bias the product into a fresh buffer
        // (`0 + v = v`: the same values either way, and no zero fill)
        let mut y = match b {
            Some(b) => {
                let mut y = Vec::with_capacity(n * m);
                (0..n).for_each(|_| y.extend_from_slice(b));
                gemm(&mut y, xm, wm, Mode::Add, Threads::Pool)?;
                y
            }
            None => gemm_new(xm, wm, Threads::Pool)?,
        };
        if self.act != DenseAct::Identity {
            let act = self.act;
            y.par_chunks_mut(PAR_MIN).for_each(|c| activate(act, c));
        }
        Ok((CpuStorage::F32(y), Shape::from((n, m))))
    }

    fn backward(
        &self,
        x: &Tensor,
        w: &Tensor,
        with_bias: bool,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (n, k) = x.dims2()?;
        let m = w.dim(1)?;
        let act = self.act;
        let (g_d, y_d, x_d, w_d) = (data(grad)?, data(res)?, data(x)?, data(w)?);
        let (g, y, xs, ws) = (
            g_d.as_slice(),
            y_d.as_slice(),
            x_d.as_slice(),
            w_d.as_slice(),
        );
        if g.len() != n * m || y.len() != n * m || xs.len() != n * k || ws.len() != k * m {
            candle_core::bail!("dense: backward got tensors of the wrong size")
        }
        // dv = dy ⊙ act′(y), in one pass (the gradient itself for a linear layer)
        let owned;
        let dv: &[f32] = if act == DenseAct::Identity {
            g
        } else {
            owned = slopes(act, g, y);
            &owned
        };
        let dev = x.device();
        // dx = dv·Wᵀ and dW = xᵀ·dv are independent: side by side on two threads, each
        // product on one, rather than one after the other on both. Each is computed only for
        // an input that is tracked: a detached weight (imagination through a detached world
        // model) gets no dW.
        let (want_x, want_w) = (x.track_op(), w.track_op());
        let side_by_side = want_x && want_w && crate::cpu::num_threads() > 1;
        let threads = if side_by_side {
            Threads::Caller
        } else {
            Threads::Pool
        };
        let grad_x = || {
            let (dv, wt) = (Mat::dense(dv, n, m), Mat::dense(ws, k, m).t());
            gemm_new(dv, wt, threads)
        };
        let grad_w = || {
            let (xt, dv) = (Mat::dense(xs, n, k).t(), Mat::dense(dv, n, m));
            gemm_new(xt, dv, threads)
        };
        let (dx, dw) = if side_by_side {
            let (a, b) = rayon::join(grad_x, grad_w);
            (Some(a?), Some(b?))
        } else {
            (
                want_x.then(grad_x).transpose()?,
                want_w.then(grad_w).transpose()?,
            )
        };
        let dx = dx.map(|dx| Tensor::from_vec(dx, (n, k), dev)).transpose()?;
        let dw = dw.map(|dw| Tensor::from_vec(dw, (k, m), dev)).transpose()?;
        let db = if with_bias {
            let db = col_sums_of_blocks(dv.par_chunks(rows_per_task(m, PAR_MIN) * m.max(1)), m);
            Some(Tensor::from_vec(db, m, dev)?)
        } else {
            None
        };
        drop((g_d, y_d, x_d, w_d));
        Ok((dx, dw, db))
    }
}

impl CustomOp2 for Dense {
    fn name(&self) -> &'static str {
        "dense"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (n, k, m) = self.dims(l1, l2, None)?;
        let x = slice(s1, l1, "dense input", n * k)?;
        let w = slice(s2, l2, "dense weight", k * m)?;
        self.forward(x, w, None, (n, k, m))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let (dx, dw, _) = self.backward(x, w, false, res, grad)?;
        Ok((dx, dw))
    }
}

impl CustomOp3 for Dense {
    fn name(&self) -> &'static str {
        "dense"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (n, k, m) = self.dims(l1, l2, Some(l3))?;
        let x = slice(s1, l1, "dense input", n * k)?;
        let w = slice(s2, l2, "dense weight", k * m)?;
        let b = slice(s3, l3, "dense bias", m)?;
        self.forward(x, w, Some(b), (n, k, m))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (dx, dw, db) = self.backward(x, w, b.track_op(), res, grad)?;
        Ok((dx, dw, db))
    }
}

/// `act(x + b)` over the last dimension of a contiguous `x` `[..., C]` with `b` `[C]`, fused
/// (the convolutions' bias and activation): one pass forward; backward one pass for
/// `dy ⊙ act′(y)` and a column sum for the bias, where candle's broadcast add reduces its
/// gradient with a strided sum over every other dimension.
#[derive(Clone, Copy, Debug)]
pub struct BiasAct {
    /// The activation.
    pub act: DenseAct,
}

impl CustomOp2 for BiasAct {
    fn name(&self) -> &'static str {
        "bias-act"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let c = l2.shape().elem_count();
        let len = l1.shape().elem_count();
        if l1.dims().last() != Some(&c) {
            candle_core::bail!(
                "bias-act: x {:?} and b {:?} do not fit",
                l1.dims(),
                l2.dims()
            )
        }
        let x = slice(s1, l1, "bias-act input", len)?;
        let b = slice(s2, l2, "bias", c)?;
        let mut y = x.to_vec();
        let act = self.act;
        y.par_chunks_mut(rows_per_task(c, PAR_MIN) * c.max(1))
            .for_each(|chunk| {
                for row in chunk.chunks_exact_mut(c) {
                    row.iter_mut().zip(b).for_each(|(v, bj)| *v += bj);
                }
                activate(act, chunk);
            });
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let c = b.elem_count();
        let n = x.elem_count();
        let (g_d, y_d) = (data(grad)?, data(res)?);
        let (g, y) = (g_d.as_slice(), y_d.as_slice());
        if g.len() != n || y.len() != n || c == 0 {
            candle_core::bail!("bias-act: backward got tensors of the wrong size")
        }
        let block = rows_per_task(c, PAR_MIN) * c;
        let mut dv = vec![0.0f32; n];
        let act = self.act;
        // dv = dy ⊙ act′(y) and its column sums in one pass over each block
        let blocks = dv
            .par_chunks_mut(block)
            .zip(g.par_chunks(block).zip(y.par_chunks(block)))
            .map(|(d, (g, y))| {
                slope_product(act, d, g, y);
                &*d
            });
        let db = col_sums_of_blocks(blocks, c);
        drop((g_d, y_d));
        let dev = x.device();
        Ok((
            x.track_op()
                .then(|| Tensor::from_vec(dv, x.shape(), dev))
                .transpose()?,
            Some(Tensor::from_vec(db, c, dev)?),
        ))
    }
}

/// `act(x + b)` with `b` broadcast over the last dimension: [`BiasAct`] on CPU, candle's ops
/// elsewhere.
pub fn bias_act(x: &Tensor, b: &Tensor, act: DenseAct) -> candle_core::Result<Tensor> {
    if crate::runtime::fused_on(x.device()) && x.dtype() == candle_core::DType::F32 && b.rank() == 1
    {
        return x.contiguous()?.apply_op2(&b.contiguous()?, BiasAct { act });
    }
    dense_act(&x.broadcast_add(b)?, act)
}

/// `act(y)` in candle ops.
pub fn dense_act(y: &Tensor, act: DenseAct) -> candle_core::Result<Tensor> {
    match act {
        DenseAct::Identity => Ok(y.clone()),
        DenseAct::Elu => y.elu(1.0),
        DenseAct::Relu => y.relu(),
        DenseAct::Sigmoid => candle_nn::ops::sigmoid(y),
    }
}

/// `act(x·W + b)` for `x` `[..., in]` (any rank ≥ 2, applied to the rows of the last
/// dimension): the fused op on CPU, candle's ops elsewhere.
pub fn dense(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    act: DenseAct,
) -> candle_core::Result<Tensor> {
    if x.rank() > 2 {
        let mut dims = x.dims().to_vec();
        let inp = dims[dims.len() - 1];
        let y = dense(&x.reshape((x.elem_count() / inp.max(1), inp))?, w, b, act)?;
        let last = dims.len() - 1;
        dims[last] = y.dim(1)?;
        return y.reshape(dims);
    }
    if crate::runtime::fused_on(x.device()) && x.rank() == 2 && x.dtype() == candle_core::DType::F32
    {
        let x = x.contiguous()?;
        let w = w.contiguous()?;
        let op = Dense { act };
        return match b {
            Some(b) => x.apply_op3(&w, &b.contiguous()?, op),
            None => x.apply_op2(&w, op),
        };
    }
    dense_ops(x, w, b, act)
}

/// The same layer in candle ops (any device; the reference the tests compare against).
pub fn dense_ops(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    act: DenseAct,
) -> candle_core::Result<Tensor> {
    let mut y = x.matmul(w)?;
    if let Some(b) = b {
        y = y.broadcast_add(b)?;
    }
    dense_act(&y, act)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};
    use girl_traits::Noise;

    fn max_err(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    }

    /// Every activation, with and without bias, against candle's ops: values and the gradients
    /// of x, W and b.
    #[test]
    fn fused_dense_matches_candle_ops() {
        let dev = Device::Cpu;
        let mut noise = Noise::new(5);
        // big enough that the element-wise passes split over threads
        let (n, k, m) = (300, 17, 301);
        let x = Var::from_tensor(&noise.randn((n, k), DType::F32, &dev).unwrap()).unwrap();
        let w = Var::from_tensor(&noise.randn((k, m), DType::F32, &dev).unwrap()).unwrap();
        let b = Var::from_tensor(&noise.randn(m, DType::F32, &dev).unwrap()).unwrap();
        let r = noise.randn((n, m), DType::F32, &dev).unwrap();
        let (mut worst_val, mut worst_grad) = (0.0f32, 0.0f32);
        for act in [
            DenseAct::Identity,
            DenseAct::Elu,
            DenseAct::Relu,
            DenseAct::Sigmoid,
        ] {
            for bias in [false, true] {
                let bb = bias.then(|| b.as_tensor());
                let yf = dense(x.as_tensor(), w.as_tensor(), bb, act).unwrap();
                let yo = dense_ops(x.as_tensor(), w.as_tensor(), bb, act).unwrap();
                let ev = max_err(&yf, &yo);
                worst_val = worst_val.max(ev);
                assert!(ev < 1e-4, "{act:?} {bias}: values");
                let gf = (&yf * &r).unwrap().sum_all().unwrap().backward().unwrap();
                let go = (&yo * &r).unwrap().sum_all().unwrap().backward().unwrap();
                let mut vars = vec![&x, &w];
                if bias {
                    vars.push(&b);
                }
                for v in vars {
                    let (a, o) = (
                        gf.get(v.as_tensor()).unwrap(),
                        go.get(v.as_tensor()).unwrap(),
                    );
                    let scale = max_err(o, &o.zeros_like().unwrap()).max(1e-3);
                    let e = max_err(a, o) / scale;
                    worst_grad = worst_grad.max(e);
                    assert!(e < 1e-4, "{act:?} bias {bias}: gradient error {e}");
                }
                assert_eq!(gf.get(b.as_tensor()).is_some(), bias);
            }
        }
        eprintln!(
            "dense parity [{}]: values {worst_val:.1e} (< 1e-4), gradients {worst_grad:.1e} (< 1e-4)",
            crate::simd::kernel()
        );
    }

    /// The fused bias + activation against candle's broadcast add and activation.
    #[test]
    fn fused_bias_act_matches_candle_ops() {
        let dev = Device::Cpu;
        let mut noise = Noise::new(8);
        let x = Var::from_tensor(&noise.randn((7, 9, 300), DType::F32, &dev).unwrap()).unwrap();
        let b = Var::from_tensor(&noise.randn(300, DType::F32, &dev).unwrap()).unwrap();
        let r = noise.randn((7, 9, 300), DType::F32, &dev).unwrap();
        for act in [DenseAct::Identity, DenseAct::Elu] {
            let yf = bias_act(x.as_tensor(), b.as_tensor(), act).unwrap();
            let yo = x.as_tensor().broadcast_add(b.as_tensor()).unwrap();
            let yo = if act == DenseAct::Elu {
                yo.elu(1.0).unwrap()
            } else {
                yo
            };
            assert!(max_err(&yf, &yo) < 1e-5);
            let gf = (&yf * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let go = (&yo * &r).unwrap().sum_all().unwrap().backward().unwrap();
            for v in [&x, &b] {
                let (a, o) = (
                    gf.get(v.as_tensor()).unwrap(),
                    go.get(v.as_tensor()).unwrap(),
                );
                let e = max_err(a, o) / max_err(o, &o.zeros_like().unwrap()).max(1e-3);
                assert!(e < 1e-4, "{act:?}: gradient error {e}");
            }
        }
    }

    /// No gradient is computed for an input that does not need one.
    #[test]
    fn constant_input_gets_no_gradient() {
        let dev = Device::Cpu;
        let x = Tensor::ones((4, 3), DType::F32, &dev).unwrap();
        let w = Var::ones((3, 2), DType::F32, &dev).unwrap();
        let y = dense(&x, w.as_tensor(), None, DenseAct::Elu).unwrap();
        let g = y.sum_all().unwrap().backward().unwrap();
        assert!(g.get(&x).is_none());
        let gw = g.get(w.as_tensor()).unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(gw, vec![vec![4.0, 4.0]; 3]);
    }

    /// A detached weight and bias (a detached model's view) get no gradient, and the input's
    /// gradient is the one the tracked layer gives.
    #[test]
    fn detached_weights_get_no_gradient_and_the_same_input_gradient() {
        let dev = Device::Cpu;
        let mut noise = Noise::new(2);
        let x = Var::from_tensor(&noise.randn((40, 9), DType::F32, &dev).unwrap()).unwrap();
        let w = Var::from_tensor(&noise.randn((9, 70), DType::F32, &dev).unwrap()).unwrap();
        let b = Var::from_tensor(&noise.randn(70, DType::F32, &dev).unwrap()).unwrap();
        let r = noise.randn((40, 70), DType::F32, &dev).unwrap();
        let loss = |w: &Tensor, b: &Tensor| {
            let y = dense(x.as_tensor(), w, Some(b), DenseAct::Elu).unwrap();
            (y * &r).unwrap().sum_all().unwrap().backward().unwrap()
        };
        let tracked = loss(w.as_tensor(), b.as_tensor());
        let detached = loss(&w.as_tensor().detach(), &b.as_tensor().detach());
        assert!(detached.get(w.as_tensor()).is_none() && detached.get(b.as_tensor()).is_none());
        let (a, o) = (
            detached.get(x.as_tensor()).unwrap(),
            tracked.get(x.as_tensor()).unwrap(),
        );
        assert_eq!(max_err(a, o), 0.0);
    }
}
