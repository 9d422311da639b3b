//! A pre-norm Transformer encoder layer over short windows as one fused CPU op with its own
//! backward pass, beside its composition of girl-nn's ops [`encoder_layer_ops`]:
//!
//! ```text
//! x₂ = x + W_o · attention(W_qkv · LN₁(x) + b_qkv) + b_o
//! y  = x₂ + W₂ · gelu(W₁ · LN₂(x₂) + b₁) + b₂
//! ```
//!
//! Composed, one layer is ten graph nodes forward, and candle's backward pass zeroes a buffer
//! of each node's size for its gradient and adds into it: for the MSAE's 64-wide rows that
//! memset and add cost about as much as the layer's matrix products. The fused op is one node:
//! its forward pass runs the whole layer on a block of [`CHUNK`] windows at a time (the block's
//! activations stay in cache), keeps what the backward pass reads, and the backward pass writes
//! `dx` and the flat parameter gradient. Each block's weight gradients are summed into their
//! own buffer and the blocks' sums added in block order, so the result does not depend on the
//! thread count.
//!
//! The parameters come packed in one flat tensor ([`EncoderDims::pack`], the layout
//! [`EncoderDims::offsets`] gives), so that one op input carries them; `cat`'s backward pass
//! hands each parameter its slice of the gradient.

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};
use rayon::prelude::*;

use crate::cpu::{col_sums, data, gelu as gelu1, gelu_slope, slice};
use crate::gemm::{gemm, MatRef, Mode, Threads};
use crate::norm::{ln_bwd_row, ln_row};
use crate::simd_fn;

/// Windows per block of the fused passes.
pub const CHUNK: usize = 32;

/// The sizes of one encoder layer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EncoderDims {
    /// Model width `d`.
    pub d: usize,
    /// Feed-forward width.
    pub ff: usize,
    /// Attention heads (divide `d`).
    pub heads: usize,
    /// The LayerNorms' variance epsilon.
    pub eps: f32,
}

/// Where each parameter starts in the packed vector.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Offsets {
    /// LN₁ weight `[d]`.
    pub ln1_w: usize,
    /// LN₁ bias `[d]`.
    pub ln1_b: usize,
    /// `W_qkv` `[d, 3d]`.
    pub wqkv: usize,
    /// `b_qkv` `[3d]`.
    pub bqkv: usize,
    /// `W_o` `[d, d]`.
    pub wo: usize,
    /// `b_o` `[d]`.
    pub bo: usize,
    /// LN₂ weight `[d]`.
    pub ln2_w: usize,
    /// LN₂ bias `[d]`.
    pub ln2_b: usize,
    /// `W₁` `[d, ff]`.
    pub w1: usize,
    /// `b₁` `[ff]`.
    pub b1: usize,
    /// `W₂` `[ff, d]`.
    pub w2: usize,
    /// `b₂` `[d]`.
    pub b2: usize,
    /// The packed length.
    pub total: usize,
}

/// One layer's parameters, as tensors (weights `[in, out]`, girl-nn's `Linear` layout).
#[derive(Clone, Copy, Debug)]
pub struct EncoderParams<'a> {
    /// LN₁ weight and bias `[d]`.
    pub ln1: (&'a Tensor, &'a Tensor),
    /// `W_qkv` `[d, 3d]`, `b_qkv` `[3d]`.
    pub qkv: (&'a Tensor, &'a Tensor),
    /// `W_o` `[d, d]`, `b_o` `[d]`.
    pub out: (&'a Tensor, &'a Tensor),
    /// LN₂ weight and bias `[d]`.
    pub ln2: (&'a Tensor, &'a Tensor),
    /// `W₁` `[d, ff]`, `b₁` `[ff]`.
    pub ff1: (&'a Tensor, &'a Tensor),
    /// `W₂` `[ff, d]`, `b₂` `[d]`.
    pub ff2: (&'a Tensor, &'a Tensor),
}

impl EncoderParams<'_> {
    /// In packing order.
    fn all(&self) -> [&Tensor; 12] {
        [
            self.ln1.0, self.ln1.1, self.qkv.0, self.qkv.1, self.out.0, self.out.1, self.ln2.0,
            self.ln2.1, self.ff1.0, self.ff1.1, self.ff2.0, self.ff2.1,
        ]
    }
}

impl EncoderDims {
    /// The packed layout.
    pub fn offsets(&self) -> Offsets {
        let (d, f) = (self.d, self.ff);
        let sizes = [d, d, d * 3 * d, 3 * d, d * d, d, d, d, d * f, f, f * d, d];
        let mut at = [0usize; 13];
        for (i, s) in sizes.iter().enumerate() {
            at[i + 1] = at[i] + s;
        }
        Offsets {
            ln1_w: at[0],
            ln1_b: at[1],
            wqkv: at[2],
            bqkv: at[3],
            wo: at[4],
            bo: at[5],
            ln2_w: at[6],
            ln2_b: at[7],
            w1: at[8],
            b1: at[9],
            w2: at[10],
            b2: at[11],
            total: at[12],
        }
    }

    /// The parameters' shapes in packing order (`ln1` weight and bias, `W_qkv`, `b_qkv`, `W_o`,
    /// `b_o`, `ln2` weight and bias, `W₁`, `b₁`, `W₂`, `b₂`).
    pub fn shapes(&self) -> [Vec<usize>; 12] {
        let (d, f) = (self.d, self.ff);
        [
            vec![d],
            vec![d],
            vec![d, 3 * d],
            vec![3 * d],
            vec![d, d],
            vec![d],
            vec![d],
            vec![d],
            vec![d, f],
            vec![f],
            vec![f, d],
            vec![d],
        ]
    }

    /// The parameters packed into one `[total]` tensor (with a graph to each).
    pub fn pack(&self, p: &EncoderParams<'_>) -> candle_core::Result<Tensor> {
        let want = self.shapes();
        let mut flat = Vec::with_capacity(12);
        for (t, w) in p.all().into_iter().zip(want) {
            if t.dims() != w.as_slice() {
                candle_core::bail!(
                    "encoder layer: a parameter is {:?}, expected {w:?}",
                    t.dims()
                )
            }
            flat.push(t.flatten_all()?);
        }
        Tensor::cat(&flat, 0)
    }

    fn check(&self) -> candle_core::Result<()> {
        if self.d == 0 || self.ff == 0 || self.heads == 0 || self.d % self.heads != 0 {
            candle_core::bail!("encoder layer: {self:?} do not fit (heads must divide d)")
        }
        Ok(())
    }
}

simd_fn! {
    /// LayerNorm of the rows of `x` ([`ln_row`] each): `xhat`, `rstd` per row, and `h`.
    #[allow(clippy::too_many_arguments)]
    fn ln_rows(x: &[f32], w: &[f32], b: &[f32], eps: f32, xhat: &mut [f32], rstd: &mut [f32], h: &mut [f32]) {
        let d = w.len();
        for (r, xr) in x.chunks_exact(d).enumerate() {
            rstd[r] = ln_row(xr, w, b, eps, &mut xhat[r * d..][..d], &mut h[r * d..][..d]);
        }
    }
}

simd_fn! {
    /// LayerNorm's backward pass over rows ([`ln_bwd_row`] each): `dx` added to, `dw` and `db`
    /// summed over the rows.
    #[allow(clippy::too_many_arguments)]
    fn ln_bwd_rows(g: &[f32], xhat: &[f32], rstd: &[f32], w: &[f32], dw: &mut [f32], db: &mut [f32], dx: &mut [f32], tmp: &mut [f32]) {
        let d = w.len();
        for (r, gr) in g.chunks_exact(d).enumerate() {
            let out = &mut dx[r * d..][..d];
            ln_bwd_row(gr, &xhat[r * d..][..d], rstd[r], w, dw, db, tmp, Some(out), true);
        }
    }
}

simd_fn! {
    /// Every row of `dst` ← `b`.
    fn fill_rows(dst: &mut [f32], b: &[f32]) {
        for row in dst.chunks_exact_mut(b.len()) {
            row.copy_from_slice(b);
        }
    }
}

simd_fn! {
    /// `y ← a + b`.
    fn add_into(y: &mut [f32], a: &[f32], b: &[f32]) {
        y.iter_mut().zip(a.iter().zip(b)).for_each(|(y, (&a, &b))| *y = a + b);
    }
}

simd_fn! {
    /// `g ← gelu(u)`.
    fn gelu_into(g: &mut [f32], u: &[f32]) {
        g.iter_mut().zip(u).for_each(|(g, &u)| *g = gelu1(u));
    }
}

simd_fn! {
    /// `d ← d ⊙ gelu′(u)`.
    fn gelu_grad_in_place(d: &mut [f32], u: &[f32]) {
        d.iter_mut().zip(u).for_each(|(d, &u)| *d *= gelu_slope(u));
    }
}

/// What the backward pass reads of one block.
#[derive(Debug)]
struct Saved {
    xhat1: Vec<f32>,
    rstd1: Vec<f32>,
    h1: Vec<f32>,
    qkv: Vec<f32>,
    a: Vec<f32>,
    xhat2: Vec<f32>,
    rstd2: Vec<f32>,
    h2: Vec<f32>,
    u: Vec<f32>,
    g: Vec<f32>,
}

/// `dst [m, n] (+)= lhs [m, k] · rhs [k, n]` on the calling thread (the blocks run side by side).
fn mm(dst: &mut [f32], lhs: MatRef<'_>, rhs: MatRef<'_>, mode: Mode) -> candle_core::Result<()> {
    gemm(dst, lhs, rhs, mode, Threads::Caller)
}

/// The forward pass of one block of windows of `w` rows: `y` from `x` (rows of `d`) and the
/// key bias (one value per row).
fn block_fwd(
    dm: &EncoderDims,
    p: &[f32],
    w: usize,
    x: &[f32],
    bias: &[f32],
    y: &mut [f32],
    save: bool,
) -> candle_core::Result<Option<Saved>> {
    let (d, ff, o) = (dm.d, dm.ff, dm.offsets());
    let r = x.len() / d;
    let mut xhat1 = vec![0.0f32; r * d];
    let mut rstd1 = vec![0.0f32; r];
    let mut h1 = vec![0.0f32; r * d];
    ln_rows(
        x,
        &p[o.ln1_w..][..d],
        &p[o.ln1_b..][..d],
        dm.eps,
        &mut xhat1,
        &mut rstd1,
        &mut h1,
    );
    // qkv = h₁ W_qkv + b_qkv
    let mut qkv = vec![0.0f32; r * 3 * d];
    fill_rows(&mut qkv, &p[o.bqkv..][..3 * d]);
    mm(
        &mut qkv,
        MatRef::dense(&h1, r, d),
        MatRef::dense(&p[o.wqkv..][..d * 3 * d], d, 3 * d),
        Mode::Add,
    )?;
    let mut a = vec![0.0f32; r * d];
    let mut scratch = vec![0.0f32; w * w + d * w];
    for ((aw, xw), bw) in a
        .chunks_exact_mut(w * d)
        .zip(qkv.chunks_exact(w * 3 * d))
        .zip(bias.chunks_exact(w))
    {
        crate::attention::seq_fwd(dm.heads, xw, bw, w, aw, &mut scratch, false);
    }
    // x₂ = x + (a W_o + b_o)
    let mut t = vec![0.0f32; r * d];
    fill_rows(&mut t, &p[o.bo..][..d]);
    mm(
        &mut t,
        MatRef::dense(&a, r, d),
        MatRef::dense(&p[o.wo..][..d * d], d, d),
        Mode::Add,
    )?;
    let mut x2 = vec![0.0f32; r * d];
    add_into(&mut x2, x, &t);
    let mut xhat2 = vec![0.0f32; r * d];
    let mut rstd2 = vec![0.0f32; r];
    let mut h2 = vec![0.0f32; r * d];
    ln_rows(
        &x2,
        &p[o.ln2_w..][..d],
        &p[o.ln2_b..][..d],
        dm.eps,
        &mut xhat2,
        &mut rstd2,
        &mut h2,
    );
    // u = h₂ W₁ + b₁, g = gelu(u)
    let mut u = vec![0.0f32; r * ff];
    fill_rows(&mut u, &p[o.b1..][..ff]);
    mm(
        &mut u,
        MatRef::dense(&h2, r, d),
        MatRef::dense(&p[o.w1..][..d * ff], d, ff),
        Mode::Add,
    )?;
    let mut g = vec![0.0f32; r * ff];
    gelu_into(&mut g, &u);
    // y = x₂ + (g W₂ + b₂)
    fill_rows(&mut t, &p[o.b2..][..d]);
    mm(
        &mut t,
        MatRef::dense(&g, r, ff),
        MatRef::dense(&p[o.w2..][..ff * d], ff, d),
        Mode::Add,
    )?;
    add_into(y, &x2, &t);
    Ok(save.then_some(Saved {
        xhat1,
        rstd1,
        h1,
        qkv,
        a,
        xhat2,
        rstd2,
        h2,
        u,
        g,
    }))
}

/// The backward pass of one block: `dx` (written) and this block's parameter gradient `dp`
/// (zeroed, `[total]`) from the output gradient `dy`.
#[allow(clippy::too_many_arguments)]
fn block_bwd(
    dm: &EncoderDims,
    p: &[f32],
    w: usize,
    s: &Saved,
    bias: &[f32],
    dy: &[f32],
    dx: &mut [f32],
    dp: &mut [f32],
) -> candle_core::Result<()> {
    let (d, ff, o) = (dm.d, dm.ff, dm.offsets());
    let r = dy.len() / d;
    let mut tmp = vec![0.0f32; d];
    // y = x₂ + g W₂ + b₂
    mm(
        &mut dp[o.w2..][..ff * d],
        MatRef::dense(&s.g, r, ff).t(),
        MatRef::dense(dy, r, d),
        Mode::Add,
    )?;
    col_sums(&mut dp[o.b2..][..d], dy);
    let mut du = vec![0.0f32; r * ff];
    mm(
        &mut du,
        MatRef::dense(dy, r, d),
        MatRef::dense(&p[o.w2..][..ff * d], ff, d).t(),
        Mode::Set,
    )?;
    gelu_grad_in_place(&mut du, &s.u);
    // u = h₂ W₁ + b₁
    mm(
        &mut dp[o.w1..][..d * ff],
        MatRef::dense(&s.h2, r, d).t(),
        MatRef::dense(&du, r, ff),
        Mode::Add,
    )?;
    col_sums(&mut dp[o.b1..][..ff], &du);
    let mut dh = vec![0.0f32; r * d];
    mm(
        &mut dh,
        MatRef::dense(&du, r, ff),
        MatRef::dense(&p[o.w1..][..d * ff], d, ff).t(),
        Mode::Set,
    )?;
    drop(du);
    // x₂'s gradient: the residual's dy plus LN₂'s backward pass
    let mut dx2 = dy.to_vec();
    {
        let (dw, db) = dp[o.ln2_w..][..2 * d].split_at_mut(d);
        ln_bwd_rows(
            &dh,
            &s.xhat2,
            &s.rstd2,
            &p[o.ln2_w..][..d],
            dw,
            db,
            &mut dx2,
            &mut tmp,
        );
    }
    // x₂ = x + a W_o + b_o
    mm(
        &mut dp[o.wo..][..d * d],
        MatRef::dense(&s.a, r, d).t(),
        MatRef::dense(&dx2, r, d),
        Mode::Add,
    )?;
    col_sums(&mut dp[o.bo..][..d], &dx2);
    let mut da = vec![0.0f32; r * d];
    mm(
        &mut da,
        MatRef::dense(&dx2, r, d),
        MatRef::dense(&p[o.wo..][..d * d], d, d).t(),
        Mode::Set,
    )?;
    let mut dqkv = vec![0.0f32; r * 3 * d];
    let mut scratch = vec![0.0f32; 2 * w * w + 2 * d * w];
    for (((gw, xw), bw), dw) in da
        .chunks_exact(w * d)
        .zip(s.qkv.chunks_exact(w * 3 * d))
        .zip(bias.chunks_exact(w))
        .zip(dqkv.chunks_exact_mut(w * 3 * d))
    {
        crate::attention::seq_bwd(dm.heads, xw, bw, gw, w, dw, &mut scratch, false);
    }
    drop(da);
    // qkv = h₁ W_qkv + b_qkv
    mm(
        &mut dp[o.wqkv..][..d * 3 * d],
        MatRef::dense(&s.h1, r, d).t(),
        MatRef::dense(&dqkv, r, 3 * d),
        Mode::Add,
    )?;
    col_sums(&mut dp[o.bqkv..][..3 * d], &dqkv);
    mm(
        &mut dh,
        MatRef::dense(&dqkv, r, 3 * d),
        MatRef::dense(&p[o.wqkv..][..d * 3 * d], d, 3 * d).t(),
        Mode::Set,
    )?;
    // x's gradient: the residual's dx₂ plus LN₁'s backward pass
    dx.copy_from_slice(&dx2);
    let (dw, db) = dp[o.ln1_w..][..2 * d].split_at_mut(d);
    ln_bwd_rows(
        &dh,
        &s.xhat1,
        &s.rstd1,
        &p[o.ln1_w..][..d],
        dw,
        db,
        dx,
        &mut tmp,
    );
    Ok(())
}

/// The fused encoder layer: `x` `[N, W, d]`, the packed parameters `[total]` and the key bias
/// `[N, W]` (0 for a real position, a large negative number for padding; no gradient).
#[derive(Debug)]
pub struct EncoderLayer {
    /// The layer's sizes.
    pub dims: EncoderDims,
    /// Whether the forward pass keeps its activations for a backward pass.
    pub save: bool,
    saved: Mutex<Vec<Saved>>,
}

impl EncoderLayer {
    /// The op for `dims`, keeping activations when `save`.
    pub fn new(dims: EncoderDims, save: bool) -> Self {
        Self {
            dims,
            save,
            saved: Mutex::new(Vec::new()),
        }
    }

    fn sizes(&self, lx: &Layout, lp: &Layout, lb: &Layout) -> candle_core::Result<(usize, usize)> {
        self.dims.check()?;
        let (&[n, w, d], &[total], &[n2, w2]) = (lx.dims(), lp.dims(), lb.dims()) else {
            candle_core::bail!("encoder layer: expected x [N, W, d], params [P] and bias [N, W]")
        };
        if d != self.dims.d || total != self.dims.offsets().total || n != n2 || w != w2 || w == 0 {
            candle_core::bail!(
                "encoder layer: x {:?}, params {:?} and bias {:?} do not fit {:?}",
                lx.dims(),
                lp.dims(),
                lb.dims(),
                self.dims
            )
        }
        Ok((n, w))
    }
}

impl CustomOp3 for EncoderLayer {
    fn name(&self) -> &'static str {
        "encoder-layer"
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
        let (n, w) = self.sizes(l1, l2, l3)?;
        let d = self.dims.d;
        let x = slice(s1, l1, "encoder-layer input", n * w * d)?;
        let p = slice(
            s2,
            l2,
            "encoder-layer parameters",
            self.dims.offsets().total,
        )?;
        let bias = slice(s3, l3, "encoder-layer bias", n * w)?;
        let mut y = vec![0.0f32; n * w * d];
        let rows = CHUNK * w;
        let saved = y
            .par_chunks_mut(rows * d)
            .zip(x.par_chunks(rows * d).zip(bias.par_chunks(rows)))
            .map(|(yc, (xc, bc))| block_fwd(&self.dims, p, w, xc, bc, yc, self.save))
            .collect::<candle_core::Result<Vec<_>>>()?;
        if self.save {
            let mut keep = self.saved.lock().unwrap_or_else(|e| e.into_inner());
            *keep = saved.into_iter().flatten().collect();
        }
        Ok((CpuStorage::F32(y), Shape::from((n, w, d))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        params: &Tensor,
        bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (n, w, d) = x.dims3()?;
        let total = self.dims.offsets().total;
        let keep = self.saved.lock().unwrap_or_else(|e| e.into_inner());
        let blocks = n.div_ceil(CHUNK);
        if keep.len() != blocks {
            candle_core::bail!(
                "encoder layer: backward pass without the forward pass's activations (built \
                 with save = false?)"
            )
        }
        let (p_d, b_d, g_d) = (data(params)?, data(bias)?, data(grad)?);
        let (p, bs, g) = (p_d.as_slice(), b_d.as_slice(), g_d.as_slice());
        if p.len() != total || bs.len() != n * w || g.len() != n * w * d {
            candle_core::bail!("encoder layer: backward got tensors of the wrong size")
        }
        let rows = CHUNK * w;
        let mut dx = vec![0.0f32; n * w * d];
        let partial = keep
            .par_iter()
            .zip(dx.par_chunks_mut(rows * d))
            .zip(g.par_chunks(rows * d).zip(bs.par_chunks(rows)))
            .map(|((s, dxc), (gc, bc))| {
                let mut dp = vec![0.0f32; total];
                block_bwd(&self.dims, p, w, s, bc, gc, dxc, &mut dp)?;
                Ok(dp)
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        // the blocks' parameter gradients added in block order
        let mut dp = vec![0.0f32; total];
        for part in &partial {
            dp.iter_mut().zip(part).for_each(|(a, b)| *a += b);
        }
        drop((p_d, b_d, g_d));
        let dev = x.device();
        Ok((
            x.track_op()
                .then(|| Tensor::from_vec(dx, x.shape(), dev))
                .transpose()?,
            params
                .track_op()
                .then(|| Tensor::from_vec(dp, total, dev))
                .transpose()?,
            None,
        ))
    }
}

/// One pre-norm encoder layer on `x` `[N, W, d]` with the key bias `[N, W]`: the fused op on
/// the CPU (f32), [`encoder_layer_ops`] elsewhere or with fused ops off
/// ([`crate::runtime::set_fused_ops`]).
pub fn encoder_layer(
    x: &Tensor,
    params: &EncoderParams<'_>,
    bias: &Tensor,
    dims: EncoderDims,
) -> girl_traits::Result<Tensor> {
    if crate::runtime::fused_on(x.device()) && x.dtype() == candle_core::DType::F32 {
        let packed = dims.pack(params)?;
        let save = x.track_op() || packed.track_op();
        return Ok(x.contiguous()?.apply_op3(
            &packed.contiguous()?,
            &bias.detach().contiguous()?,
            EncoderLayer::new(dims, save),
        )?);
    }
    encoder_layer_ops(x, params, bias, dims)
}

/// [`encoder_layer`] composed of girl-nn's ops (LayerNorm, dense, attention, GELU), each fused
/// or not as [`crate::runtime::set_fused_ops`] says: the reference, and the path off the CPU or
/// with fused ops off.
pub fn encoder_layer_ops(
    x: &Tensor,
    p: &EncoderParams<'_>,
    bias: &Tensor,
    dims: EncoderDims,
) -> girl_traits::Result<Tensor> {
    dims.check()?;
    let eps = f64::from(dims.eps);
    let lin = |x: &Tensor, (w, b): (&Tensor, &Tensor)| {
        crate::dense::dense(x, w, Some(b), crate::DenseAct::Identity)
    };
    let h = crate::layers::layer_norm(x, p.ln1.0, p.ln1.1, eps)?;
    let a = crate::attention::attention(&lin(&h, p.qkv)?, bias, dims.heads)?;
    let x = (x + lin(&a, p.out)?)?;
    let h = crate::layers::layer_norm(&x, p.ln2.0, p.ln2.1, eps)?;
    let u = crate::gelu::gelu(&lin(&h, p.ff1)?)?;
    Ok((&x + lin(&u, p.ff2)?)?)
}

#[cfg(test)]
mod tests;
