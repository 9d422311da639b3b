//! The actor's and critic's networks: two-layer ELU MLPs with optional FiLM task conditioning
//! and a spectrally normalised final layer, on girl-nn's [`Linear`] (`W` `[in, out]`): each
//! hidden layer is one fused dense + ELU op on the CPU ([`girl_nn::dense`]), candle's ops
//! elsewhere or with [`girl_nn::runtime::set_fused_ops`] off.

use candle_core::{DType, Device, Tensor, Var, D};
use candle_nn::{Init, VarBuilder, VarMap};
use girl_nn::{DenseAct, Linear};
use girl_traits::Error as TraitsError;

use crate::Result;

/// A variable `prefix.name` of shape `dims` in `varmap` (zeros until `reseed` draws it).
fn var(
    varmap: &VarMap,
    dev: &Device,
    prefix: &str,
    name: &str,
    dims: &[usize],
    init: Init,
) -> Result<Var> {
    let vb = VarBuilder::from_varmap(varmap, DType::F32, dev).pp(prefix);
    let _ = vb.get_with_hints(dims, name, init)?;
    varmap
        .data()
        .lock()
        .map_err(|_| TraitsError::invalid("varmap", "poisoned lock"))?
        .get(&format!("{prefix}.{name}"))
        .cloned()
        .ok_or_else(|| TraitsError::invalid("varmap", format!("{prefix}.{name} missing")).into())
}

/// A layer `prefix.{weight [in, out], bias [out]}` of variables in `varmap`.
fn linear(varmap: &VarMap, dev: &Device, prefix: &str, inp: usize, out: usize) -> Result<Linear> {
    let w = var(varmap, dev, prefix, "weight", &[inp, out], Init::Const(0.0))?;
    let b = var(varmap, dev, prefix, "bias", &[out], Init::Const(0.0))?;
    Ok(Linear::new(
        w.as_tensor().clone(),
        Some(b.as_tensor().clone()),
    )?)
}

/// A final linear layer with spectral normalisation: `W / σ(W)`, σ estimated by one power
/// iteration per training forward pass with a persistent vector `u` (Miyato et al. 2018).
pub(super) struct SpectralLinear {
    /// `[in, out]`.
    weight: Tensor,
    bias: Tensor,
    /// `[out]`.
    u: Var,
}

impl SpectralLinear {
    fn new(varmap: &VarMap, dev: &Device, prefix: &str, inp: usize, out: usize) -> Result<Self> {
        let lin = linear(varmap, dev, prefix, inp, out)?;
        let bias = lin
            .b
            .ok_or_else(|| TraitsError::invalid("linear", "no bias"))?;
        let u = var(
            varmap,
            dev,
            prefix,
            "sn_u",
            &[out],
            Init::Randn {
                mean: 0.0,
                stdev: 1.0,
            },
        )?;
        Ok(Self {
            weight: lin.w,
            bias,
            u,
        })
    }

    /// σ(W) by one power iteration; updates `u` when `train`.
    fn sigma(&self, train: bool) -> Result<Tensor> {
        // the stored matrix is Wᵀ ([in, out]); the iteration is written for W [out, in]
        let wt = self.weight.detach();
        let normalise = |x: Tensor| -> Result<Tensor> {
            Ok(x.broadcast_div(&(x.sqr()?.sum_all()?.sqrt()? + 1e-12)?)?)
        };
        let u = self.u.as_tensor().unsqueeze(1)?; // [out, 1]
        let v = normalise(wt.matmul(&u)?)?; // Wᵀu, [in, 1]
        let u_new = normalise(wt.t()?.matmul(&v)?)?; // W v, [out, 1]
        if train {
            self.u.set(&u_new.squeeze(1)?)?;
        }
        // σ = uᵀ W v, differentiable in W
        Ok(u_new
            .t()?
            .matmul(&self.weight.t()?.matmul(&v)?)?
            .squeeze(0)?
            .squeeze(0)?)
    }

    /// A copy of the power iteration's vector `u`.
    fn power_vector(&self) -> Result<Tensor> {
        Ok(self.u.as_tensor().copy()?)
    }

    /// `x` `[..., in]` → `x·(W / σ)ᵀ + b` `[..., out]`.
    fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let w = self.weight.broadcast_div(&self.sigma(train)?)?;
        Ok(Linear::new(w, Some(self.bias.clone()))?.fwd(x)?)
    }
}

/// A two-layer ELU MLP with optional FiLM conditioning and a spectrally normalised head.
pub(super) struct Mlp {
    layers: Vec<Linear>,
    film: Vec<Linear>,
    head: SpectralLinear,
}

impl Mlp {
    pub(super) fn new(
        varmap: &VarMap,
        dev: &Device,
        prefix: &str,
        inp: usize,
        hidden: usize,
        out: usize,
        tasks: usize,
    ) -> Result<Self> {
        let layers = vec![
            linear(varmap, dev, &format!("{prefix}.l0"), inp, hidden)?,
            linear(varmap, dev, &format!("{prefix}.l1"), hidden, hidden)?,
        ];
        // FiLM: γ, β from the task one-hot, zero (identity modulation) at the start
        let film = if tasks > 1 {
            (0..2)
                .map(|i| linear(varmap, dev, &format!("{prefix}.film{i}"), tasks, 2 * hidden))
                .collect::<Result<Vec<_>>>()?
        } else {
            Vec::new()
        };
        let head = SpectralLinear::new(varmap, dev, &format!("{prefix}.head"), hidden, out)?;
        Ok(Self { layers, film, head })
    }

    /// A copy of the head's power-iteration vector, which a forward pass with `train` moves.
    pub(super) fn head_power_vector(&self) -> Result<Tensor> {
        self.head.power_vector()
    }

    /// The network on `x` `[..., F]` (and task one-hots `[..., tasks]`) → `[..., out]`.
    pub(super) fn forward(&self, x: &Tensor, task: Option<&Tensor>, train: bool) -> Result<Tensor> {
        let mut h = x.clone();
        for (i, l) in self.layers.iter().enumerate() {
            h = match (self.film.get(i), task) {
                (Some(film), Some(task)) => {
                    let y = l.fwd(&h)?;
                    let gb = film.fwd(task)?;
                    let n = gb.dim(D::Minus1)? / 2;
                    let gamma = (gb.narrow(D::Minus1, 0, n)? + 1.0)?;
                    y.broadcast_mul(&gamma)?
                        .broadcast_add(&gb.narrow(D::Minus1, n, n)?)?
                        .elu(1.0)?
                }
                _ => l.fwd_act(&h, DenseAct::Elu)?,
            };
        }
        self.head.forward(&h, train)
    }
}
