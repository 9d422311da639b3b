//! Optimisation: gradient clipping by global norm, and an Adam whose state can be checkpointed
//! (candle-nn's `AdamW` keeps its moments private), with a fused single-pass update for `f32`
//! CPU variables.

use std::collections::HashMap;

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};
use girl_traits::{Error, Result};
use serde::{Deserialize, Serialize};

use crate::state::{restore_f64s, restore_tensor};

/// Scales the gradients of `vars` so that their global ℓ2 norm is at most `max_norm`, as
/// PyTorch's `clip_grad_norm_`; returns the norm before clipping. A non-finite norm is an error
/// (the gradients are left as they were).
pub fn clip_grad_norm(grads: &mut GradStore, vars: &[Var], max_norm: f64) -> Result<f64> {
    let mut sq = 0.0f64;
    for v in vars {
        if let Some(g) = grads.get(v.as_tensor()) {
            sq += match crate::simd::cpu_slice(g) {
                Some(x) => x
                    .as_slice()
                    .iter()
                    .map(|&a| (a as f64) * (a as f64))
                    .sum::<f64>(),
                None => g
                    .sqr()?
                    .sum_all()?
                    .to_dtype(candle_core::DType::F64)?
                    .to_scalar::<f64>()?,
            };
        }
    }
    let norm = sq.sqrt();
    if !norm.is_finite() {
        return Err(Error::NonFinite {
            what: "gradient norm".into(),
            value: norm,
        });
    }
    if norm > max_norm {
        let scale = max_norm / (norm + 1e-6);
        for v in vars {
            if let Some(g) = grads.remove(v.as_tensor()) {
                grads.insert(v.as_tensor(), (g * scale)?);
            }
        }
    }
    Ok(norm)
}

/// Adam's hyper-parameters (PyTorch's defaults except the learning rate).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdamParams {
    /// Learning rate.
    pub lr: f64,
    /// β₁.
    pub beta1: f64,
    /// β₂.
    pub beta2: f64,
    /// ε.
    pub eps: f64,
    /// Decoupled weight decay (AdamW); 0 is Adam.
    pub weight_decay: f64,
}

impl Default for AdamParams {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
        }
    }
}

impl AdamParams {
    /// Adam with learning rate `lr` and PyTorch's other defaults.
    pub fn with_lr(lr: f64) -> Self {
        Self {
            lr,
            ..Self::default()
        }
    }
}

/// Adam over named variables, with its moments and step count exposed for checkpoints.
///
/// The update is PyTorch's: `m ← β₁m + (1−β₁)g`, `v ← β₂v + (1−β₂)g²`,
/// `θ ← θ − lr·(m/(1−β₁ᵗ)) / (√(v/(1−β₂ᵗ)) + ε)` (minus `lr·wd·θ` with weight decay).
/// Variables without a gradient in a step are left untouched.
pub struct Adam {
    params: AdamParams,
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    step: u64,
}

impl Adam {
    /// An optimiser over `vars` (names must be unique; they key the saved state).
    pub fn new(vars: Vec<(String, Var)>, params: AdamParams) -> Result<Self> {
        for (name, v) in [
            ("lr", params.lr),
            ("beta1", params.beta1),
            ("beta2", params.beta2),
            ("eps", params.eps),
        ] {
            girl_traits::ensure_finite(name, v)?;
        }
        if !(params.lr > 0.0
            && (0.0..1.0).contains(&params.beta1)
            && (0.0..1.0).contains(&params.beta2))
        {
            return Err(Error::invalid(
                "Adam",
                format!("{params:?}: need lr > 0 and betas in [0, 1)"),
            ));
        }
        let mut seen = std::collections::HashSet::new();
        for (n, _) in &vars {
            if !seen.insert(n.clone()) {
                return Err(Error::invalid(
                    "Adam variables",
                    format!("duplicate name `{n}`"),
                ));
            }
        }
        let m = vars
            .iter()
            .map(|(_, v)| v.as_tensor().zeros_like())
            .collect::<candle_core::Result<Vec<_>>>()?;
        let v = m.clone();
        Ok(Self {
            params,
            vars,
            m,
            v,
            step: 0,
        })
    }

    /// The hyper-parameters.
    pub fn params(&self) -> &AdamParams {
        &self.params
    }

    /// Sets the learning rate.
    pub fn set_lr(&mut self, lr: f64) {
        self.params.lr = lr;
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// The optimised variables.
    pub fn vars(&self) -> Vec<Var> {
        self.vars.iter().map(|(_, v)| v.clone()).collect()
    }

    /// Applies one update from `grads`.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step += 1;
        let p = self.params;
        let t = self.step as i32;
        let bc1 = 1.0 - p.beta1.powi(t);
        let bc2 = 1.0 - p.beta2.powi(t);
        for (i, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            if let Some((theta, m, v)) =
                fused_update(var.as_tensor(), g, &self.m[i], &self.v[i], &p, bc1, bc2)?
            {
                var.set(&theta)?;
                self.m[i] = m;
                self.v[i] = v;
                continue;
            }
            // detached: a gradient carries the op graph of the backward pass, and moments
            // built from it would keep every past step's graph alive (memory grows per step)
            let g = g.detach();
            let m = ((&self.m[i] * p.beta1)? + (&g * (1.0 - p.beta1))?)?.detach();
            let v = ((&self.v[i] * p.beta2)? + (g.sqr()? * (1.0 - p.beta2))?)?.detach();
            let update = ((&m / bc1)? / ((&v / bc2)?.sqrt()? + p.eps)?)?;
            let mut theta = var.as_tensor().clone();
            if p.weight_decay > 0.0 {
                theta = (&theta * (1.0 - p.lr * p.weight_decay))?;
            }
            var.set(&(theta - (update * p.lr)?)?)?;
            self.m[i] = m;
            self.v[i] = v;
        }
        Ok(())
    }

    /// The state as named tensors (`{prefix}m.{name}`, `{prefix}v.{name}`, `{prefix}step`),
    /// ready for safetensors.
    pub fn state(&self, prefix: &str) -> Result<Vec<(String, Tensor)>> {
        let mut out = Vec::with_capacity(2 * self.vars.len() + 1);
        for (i, (name, _)) in self.vars.iter().enumerate() {
            out.push((format!("{prefix}m.{name}"), self.m[i].clone()));
            out.push((format!("{prefix}v.{name}"), self.v[i].clone()));
        }
        let step = Tensor::new(&[self.step as f64], &candle_core::Device::Cpu)?;
        out.push((format!("{prefix}step"), step));
        Ok(out)
    }

    /// Restores a state written by [`Adam::state`]; every moment must be present with its
    /// variable's shape.
    pub fn load_state(&mut self, prefix: &str, tensors: &HashMap<String, Tensor>) -> Result<()> {
        let get = |key: String, like: &Var| restore_tensor(tensors, &key, like);
        let mut m = Vec::with_capacity(self.vars.len());
        let mut v = Vec::with_capacity(self.vars.len());
        for (name, var) in &self.vars {
            m.push(get(format!("{prefix}m.{name}"), var)?);
            v.push(get(format!("{prefix}v.{name}"), var)?);
        }
        let step = restore_f64s(tensors, &format!("{prefix}step"))?;
        let step = *step
            .first()
            .ok_or_else(|| Error::invalid("optimiser state", "empty step tensor"))?;
        self.m = m;
        self.v = v;
        self.step = step as u64;
        Ok(())
    }
}

/// One Adam update of a contiguous `f32` CPU variable in a single pass over raw buffers (the
/// tensor-op version is about a dozen ops, each allocating a buffer of the variable's size);
/// `None` when the tensors are not of that kind. Returns the new `θ, m, v`.
fn fused_update(
    theta: &Tensor,
    g: &Tensor,
    m: &Tensor,
    v: &Tensor,
    p: &AdamParams,
    bc1: f64,
    bc2: f64,
) -> Result<Option<(Tensor, Tensor, Tensor)>> {
    let n = theta.elem_count();
    if g.elem_count() != n || m.elem_count() != n || v.elem_count() != n {
        return Ok(None);
    }
    let (b1, b2) = (p.beta1 as f32, p.beta2 as f32);
    let (lr, eps) = (p.lr as f32, p.eps as f32);
    let decay = (1.0 - p.lr * p.weight_decay) as f32;
    let (inv_bc1, inv_bc2) = ((1.0 / bc1) as f32, (1.0 / bc2) as f32);
    let [Some(th_d), Some(g_d), Some(m_d), Some(v_d)] =
        [theta, g, m, v].map(crate::simd::cpu_slice)
    else {
        return Ok(None);
    };
    let (th, g, m, v) = (
        th_d.as_slice(),
        g_d.as_slice(),
        m_d.as_slice(),
        v_d.as_slice(),
    );
    if [th.len(), g.len(), m.len(), v.len()] != [n; 4] {
        return Ok(None);
    }
    let mut out = (vec![0f32; n], vec![0f32; n], vec![0f32; n]);
    for i in 0..n {
        let mi = b1 * m[i] + (1.0 - b1) * g[i];
        let vi = b2 * v[i] + (1.0 - b2) * g[i] * g[i];
        let update = (mi * inv_bc1) / ((vi * inv_bc2).sqrt() + eps);
        out.0[i] = th[i] * decay - lr * update;
        out.1[i] = mi;
        out.2[i] = vi;
    }
    drop((th_d, g_d, m_d, v_d));
    let (dims, dev) = (theta.dims(), theta.device());
    Ok(Some((
        Tensor::from_vec(out.0, dims, dev)?,
        Tensor::from_vec(out.1, dims, dev)?,
        Tensor::from_vec(out.2, dims, dev)?,
    )))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    #[test]
    fn clipping_bounds_the_global_norm() {
        let dev = Device::Cpu;
        let a = Var::from_tensor(&Tensor::new(&[3.0f64, 4.0], &dev).unwrap()).unwrap();
        let loss = (a.as_tensor().sqr().unwrap() * 0.5)
            .unwrap()
            .sum_all()
            .unwrap(); // grad = a
        let mut grads = loss.backward().unwrap();
        let before = clip_grad_norm(&mut grads, std::slice::from_ref(&a), 1.0).unwrap();
        assert!((before - 5.0).abs() < 1e-12);
        let g = grads.get(a.as_tensor()).unwrap().to_vec1::<f64>().unwrap();
        let after = (g[0] * g[0] + g[1] * g[1]).sqrt();
        assert!((after - 1.0).abs() < 1e-5, "{after}");
    }

    /// One Adam step from zero moments moves every coordinate by `lr` against its gradient's
    /// sign (PyTorch gives the same), and a restored state continues identically.
    #[test]
    fn adam_matches_the_reference_update_and_resumes() {
        let dev = Device::Cpu;
        let make = || Var::from_tensor(&Tensor::new(&[1.0f64, -2.0, 0.5], &dev).unwrap()).unwrap();
        let loss_of = |x: &Var| {
            (x.as_tensor().sqr().unwrap() * Tensor::new(&[1.0f64, 3.0, -2.0], &dev).unwrap())
                .unwrap()
                .sum_all()
                .unwrap()
        };
        let a = make();
        let mut opt = Adam::new(vec![("x".into(), a.clone())], AdamParams::with_lr(0.1)).unwrap();
        opt.step(&loss_of(&a).backward().unwrap()).unwrap();
        let got = a.as_tensor().to_vec1::<f64>().unwrap();
        for (g, want) in got.iter().zip([0.9, -1.9, 0.6]) {
            assert!((g - want).abs() < 1e-6, "{got:?}");
        }
        for _ in 0..3 {
            opt.step(&loss_of(&a).backward().unwrap()).unwrap();
        }
        let saved: HashMap<String, Tensor> = opt.state("opt.").unwrap().into_iter().collect();
        let b = Var::from_tensor(a.as_tensor()).unwrap();
        let mut opt2 = Adam::new(vec![("x".into(), b.clone())], AdamParams::with_lr(0.1)).unwrap();
        opt2.load_state("opt.", &saved).unwrap();
        for _ in 0..5 {
            opt.step(&loss_of(&a).backward().unwrap()).unwrap();
            opt2.step(&loss_of(&b).backward().unwrap()).unwrap();
        }
        assert_eq!(
            a.as_tensor().to_vec1::<f64>().unwrap(),
            b.as_tensor().to_vec1::<f64>().unwrap()
        );
        assert_eq!(opt2.steps(), 9);
        let mut missing = saved.clone();
        missing.remove("opt.v.x");
        assert!(opt2.load_state("opt.", &missing).is_err());
    }

    /// The fused f32 CPU update and the tensor-op update (taken for f64) agree over several
    /// steps with weight decay.
    #[test]
    fn fused_f32_update_matches_the_tensor_op_update() {
        let dev = Device::Cpu;
        let init: Vec<f64> = (0..37).map(|i| ((i * 7) % 11) as f64 / 5.0 - 1.0).collect();
        let w: Vec<f64> = (0..37).map(|i| ((i * 5) % 13) as f64 / 6.0 - 1.0).collect();
        let params = AdamParams {
            lr: 0.05,
            weight_decay: 0.1,
            ..AdamParams::default()
        };
        let run = |dtype: DType| -> Vec<f64> {
            let x = Var::from_tensor(
                &Tensor::new(init.as_slice(), &dev)
                    .unwrap()
                    .to_dtype(dtype)
                    .unwrap(),
            )
            .unwrap();
            let wt = Tensor::new(w.as_slice(), &dev)
                .unwrap()
                .to_dtype(dtype)
                .unwrap();
            let mut opt = Adam::new(vec![("x".into(), x.clone())], params).unwrap();
            for _ in 0..6 {
                let loss = (x.as_tensor().sqr().unwrap() * &wt)
                    .unwrap()
                    .sum_all()
                    .unwrap();
                opt.step(&loss.backward().unwrap()).unwrap();
            }
            x.as_tensor()
                .to_dtype(DType::F64)
                .unwrap()
                .to_vec1::<f64>()
                .unwrap()
        };
        let (fused, ops) = (run(DType::F32), run(DType::F64));
        assert_ne!(fused, init);
        for (a, b) in fused.iter().zip(&ops) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }
}
