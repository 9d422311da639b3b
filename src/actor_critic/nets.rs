//! The actor's and critic's networks: two-layer ELU MLPs with optional FiLM task conditioning
//! and a spectrally normalised final layer.

use candle_core::{DType, Device, Tensor, Var, D};
use candle_nn::{Init, VarBuilder, VarMap};
use girl_traits::Error as TraitsError;

use crate::Result;

/// A final linear layer with spectral normalisation: `W / σ(W)`, σ estimated by one power
/// iteration per training forward pass with a persistent vector `u` (Miyato et al. 2018).
pub(super) struct SpectralLinear {
    weight: Tensor,
    bias: Tensor,
    u: Var,
}

impl SpectralLinear {
    fn new(
        vb: &VarBuilder<'_>,
        varmap: &VarMap,
        prefix: &str,
        inp: usize,
        out: usize,
    ) -> Result<Self> {
        let lin = candle_nn::linear(inp, out, vb.pp(prefix))?;
        let weight = lin.weight().clone();
        let bias = lin
            .bias()
            .cloned()
            .ok_or_else(|| TraitsError::invalid("linear", "no bias"))?;
        let _ = vb.pp(prefix).get_with_hints(
            out,
            "sn_u",
            Init::Randn {
                mean: 0.0,
                stdev: 1.0,
            },
        )?;
        let u = varmap
            .data()
            .lock()
            .map_err(|_| TraitsError::invalid("varmap", "poisoned lock"))?
            .get(&format!("{prefix}.sn_u"))
            .cloned()
            .ok_or_else(|| TraitsError::invalid("varmap", format!("{prefix}.sn_u missing")))?;
        Ok(Self { weight, bias, u })
    }

    /// σ(W) by one power iteration; updates `u` when `train`.
    fn sigma(&self, train: bool) -> Result<Tensor> {
        let w = self.weight.detach();
        let normalise = |x: Tensor| -> Result<Tensor> {
            Ok(x.broadcast_div(&(x.sqr()?.sum_all()?.sqrt()? + 1e-12)?)?)
        };
        let u = self.u.as_tensor().unsqueeze(1)?; // [out, 1]
        let v = normalise(w.t()?.matmul(&u)?)?; // [in, 1]
        let u_new = normalise(w.matmul(&v)?)?;
        if train {
            self.u.set(&u_new.squeeze(1)?)?;
        }
        // σ = uᵀ W v, differentiable in W
        Ok(u_new
            .t()?
            .matmul(&self.weight.matmul(&v)?)?
            .squeeze(0)?
            .squeeze(0)?)
    }

    fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let w = self.weight.broadcast_div(&self.sigma(train)?)?;
        Ok(x.broadcast_matmul(&w.t()?)?.broadcast_add(&self.bias)?)
    }
}

/// A two-layer ELU MLP with optional FiLM conditioning and a spectrally normalised head.
pub(super) struct Mlp {
    layers: Vec<candle_nn::Linear>,
    film: Vec<candle_nn::Linear>,
    head: SpectralLinear,
}

impl Mlp {
    pub(super) fn new(
        varmap: &VarMap,
        prefix: &str,
        inp: usize,
        hidden: usize,
        out: usize,
        tasks: usize,
    ) -> Result<Self> {
        let vb = VarBuilder::from_varmap(varmap, DType::F32, &Device::Cpu);
        let vb = vb.pp(prefix);
        let layers = vec![
            candle_nn::linear(inp, hidden, vb.pp("l0"))?,
            candle_nn::linear(hidden, hidden, vb.pp("l1"))?,
        ];
        let film = if tasks > 1 {
            // FiLM: γ, β from the task one-hot, initialised at zero (identity modulation)
            (0..2)
                .map(|i| {
                    let p = vb.pp(format!("film{i}"));
                    let w = p.get_with_hints((2 * hidden, tasks), "weight", Init::Const(0.0))?;
                    let b = p.get_with_hints(2 * hidden, "bias", Init::Const(0.0))?;
                    Ok(candle_nn::Linear::new(w, Some(b)))
                })
                .collect::<Result<Vec<_>>>()?
        } else {
            Vec::new()
        };
        let root = VarBuilder::from_varmap(varmap, DType::F32, &Device::Cpu);
        let head = SpectralLinear::new(&root, varmap, &format!("{prefix}.head"), hidden, out)?;
        Ok(Self { layers, film, head })
    }

    pub(super) fn forward(&self, x: &Tensor, task: Option<&Tensor>, train: bool) -> Result<Tensor> {
        use candle_core::Module;
        let mut h = x.clone();
        for (i, l) in self.layers.iter().enumerate() {
            h = l.forward(&h)?;
            if let (Some(f), Some(task)) = (self.film.get(i), task) {
                let gb = f.forward(task)?;
                let n = gb.dim(D::Minus1)? / 2;
                let gamma = (gb.narrow(D::Minus1, 0, n)? + 1.0)?;
                h = h
                    .broadcast_mul(&gamma)?
                    .broadcast_add(&gb.narrow(D::Minus1, n, n)?)?;
            }
            h = h.elu(1.0)?;
        }
        self.head.forward(&h, train)
    }
}
