//! The world model: encoders, the GRU + posterior recurrence (eq:posterior), the gated ensemble
//! prior (eq:prior, eq:gate), decoders and heads, and their batched forward passes.

use std::collections::BTreeMap;

use candle_core::{DType, Device, Tensor, Var, D};
use candle_nn::ops::sigmoid;
use girl_traits::{DiagGaussian, Noise};

use crate::error::{invalid, shape, Result};
use crate::params::{Init, Params, View};
use crate::{EnsemblePrior, ParamGroup, RssmConfig};

mod decode;
use girl_nn::conv::conv2d_nhwc_act;
use girl_nn::DenseAct;

/// Observations of a batch of sequences; the fields the config declares must be present.
#[derive(Clone, Debug, Default)]
pub struct Observations {
    /// State vectors `[B, T, d_s]`.
    pub state: Option<Tensor>,
    /// Frames `[B, T, C, H, W]`, `f32` in `[0, 1]` (the layout of `girl_traits::ObsBatch`).
    pub pixels: Option<Tensor>,
}

/// A batch of B sequences of T steps, in the replay's convention: at step t the agent arrives at
/// `o_t` by taking `a_{t−1}` (stored at index t, zero at episode starts) and receives `r_t`.
#[derive(Clone, Debug)]
pub struct SequenceBatch {
    /// Observations.
    pub obs: Observations,
    /// `a_{t−1}` at index t, `[B, T, A]`.
    pub actions: Tensor,
    /// `r_t`, `[B, T]`.
    pub rewards: Tensor,
    /// 1 where `o_t` starts an episode (the recurrent state is reset there), else 0; `[B, T]`.
    pub is_first: Tensor,
    /// 1 where `o_t` is terminal (the continue target is 0 there), else 0; `[B, T]`.
    pub terminal: Tensor,
    /// The grounding vectors `c_t` from a grounder, `[B, T, d_g]` (never differentiated by
    /// `L_cm` or the semantic head; the prior's gate may pass gradient into it).
    pub grounding: Tensor,
    /// The task of each sequence, when the config has a task embedding (`[B]`, each `< tasks`).
    pub tasks: Option<Vec<usize>>,
}

/// The deterministic and stochastic state of N trajectories.
#[derive(Clone, Debug)]
pub struct LatentState {
    /// `h`, `[N, deter]`.
    pub h: Tensor,
    /// `z`, `[N, stoch]`.
    pub z: Tensor,
}

impl LatentState {
    /// The feature `[h, z]` the heads and a policy read, `[N, deter + stoch]`.
    pub fn feat(&self) -> Result<Tensor> {
        Ok(Tensor::cat(&[&self.h, &self.z], D::Minus1)?)
    }
}

/// The posterior roll over a batch.
#[derive(Clone, Debug)]
pub struct Posterior {
    /// `h_t`, `[B, T, deter]`.
    pub h: Tensor,
    /// `z_t ~ q`, `[B, T, stoch]` (reparameterised samples).
    pub z: Tensor,
    /// `q_φ(z_t | h_t, o_t)`, `[B, T, stoch]`.
    pub dist: DiagGaussian,
}

impl Posterior {
    /// The state at step `t` of every sequence.
    pub fn state_at(&self, t: usize) -> Result<LatentState> {
        Ok(LatentState {
            h: self.h.narrow(1, t, 1)?.squeeze(1)?,
            z: self.z.narrow(1, t, 1)?.squeeze(1)?,
        })
    }

    /// Every position as a start state, flattened `[B·T, ·]` (imagination starts from these).
    pub fn flat_states(&self) -> Result<LatentState> {
        let (b, t, h) = self.h.dims3()?;
        let d = self.z.dim(2)?;
        Ok(LatentState {
            h: self.h.reshape((b * t, h))?,
            z: self.z.reshape((b * t, d))?,
        })
    }
}

/// Which implementation of the GRU + posterior recurrence [`Rssm::observe`] runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum RollPath {
    /// One fused op with a hand-written backward ([`crate::fused::recur`]); CPU only.
    Fused,
    /// A loop of candle ops (any device).
    Ops,
}

/// The grounded RSSM world model. Weights live in named [`Var`]s (see [`ParamGroup`]).
pub struct Rssm {
    pub(crate) cfg: RssmConfig,
    pub(crate) vars: BTreeMap<String, Var>,
    pub(crate) params: Params,
    pub(crate) device: Device,
}

impl std::fmt::Debug for Rssm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Rssm")
            .field("cfg", &self.cfg)
            .field("vars", &self.vars.len())
            .finish()
    }
}

/// `σ = 2·sigmoid(raw/2) + min_std` (bounded in `[min_std, 2 + min_std]`).
pub(crate) fn std_from_raw(raw: &Tensor, min_std: f64) -> Result<Tensor> {
    Ok(sigmoid(&raw.affine(0.5, 0.0)?)?.affine(2.0, min_std)?)
}

fn check_dims(what: &str, t: &Tensor, want: &[usize]) -> Result<()> {
    if t.dims() != want {
        return Err(shape(what, want, t.dims()));
    }
    if t.dtype() != DType::F32 {
        return Err(invalid(
            what,
            format!("dtype {:?}, expected F32", t.dtype()),
        ));
    }
    Ok(())
}

impl Rssm {
    /// A freshly initialised model (PyTorch's default `U(±1/√fan_in)` initialisation, seeded).
    pub fn new(cfg: RssmConfig, device: &Device, seed: u64) -> Result<Self> {
        cfg.validate()?;
        let mut vars = BTreeMap::new();
        let params = {
            let mut init = Init {
                vars: &mut vars,
                noise: Noise::new(seed),
                device: device.clone(),
            };
            Params::build(&cfg, &mut init)?
        };
        Ok(Self {
            cfg,
            vars,
            params,
            device: device.clone(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &RssmConfig {
        &self.cfg
    }

    /// The device the weights live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Every variable by name.
    pub fn vars(&self) -> &BTreeMap<String, Var> {
        &self.vars
    }

    /// The variable `name`, if the model has one.
    pub fn var(&self, name: &str) -> Option<&Var> {
        self.vars.get(name)
    }

    /// The variables of `group`.
    pub fn group_vars(&self, group: ParamGroup) -> Vec<Var> {
        self.vars
            .iter()
            .filter(|(n, _)| group.contains(n))
            .map(|(_, v)| v.clone())
            .collect()
    }

    /// The number of scalar parameters.
    pub fn num_params(&self) -> usize {
        self.vars.values().map(|v| v.elem_count()).sum()
    }

    /// A view of the weights with gradients stopped: same values, no autodiff graph (for
    /// evaluation, long open-loop rolls, and imagination whose gradients must not reach the
    /// model).
    pub fn detached(&self) -> Result<Rssm> {
        let params = Params::build(
            &self.cfg,
            &mut View {
                vars: &self.vars,
                detach: true,
            },
        )?;
        Ok(Rssm {
            cfg: self.cfg.clone(),
            vars: self.vars.clone(),
            params,
            device: self.device.clone(),
        })
    }

    /// The ensemble prior as a [`girl_traits::Prior`] (shares the weights).
    pub fn prior(&self) -> EnsemblePrior {
        EnsemblePrior {
            params: self.params.prior.clone(),
            cfg: self.cfg.clone(),
        }
    }

    /// Checks a batch against the config; returns `(B, T)`.
    pub fn check_batch(&self, batch: &SequenceBatch) -> Result<(usize, usize)> {
        let (b, t) = self.check_obs(&batch.obs)?;
        let c = &self.cfg;
        check_dims("actions", &batch.actions, &[b, t, c.action_dim])?;
        check_dims("rewards", &batch.rewards, &[b, t])?;
        check_dims("is_first", &batch.is_first, &[b, t])?;
        check_dims("terminal", &batch.terminal, &[b, t])?;
        check_dims("grounding", &batch.grounding, &[b, t, c.d_g])?;
        self.check_tasks(batch.tasks.as_deref(), b)?;
        Ok((b, t))
    }

    pub(crate) fn check_tasks(&self, tasks: Option<&[usize]>, n: usize) -> Result<()> {
        match (self.cfg.tasks, tasks) {
            (0, None) => Ok(()),
            (0, Some(_)) => Err(invalid(
                "tasks",
                "given, but the config has no task embedding (tasks = 0)",
            )),
            (_, None) => Err(invalid(
                "tasks",
                format!(
                    "the config embeds {} tasks: give each sequence's task",
                    self.cfg.tasks
                ),
            )),
            (k, Some(ts)) => {
                if ts.len() != n {
                    return Err(shape("tasks", n, ts.len()));
                }
                match ts.iter().find(|&&x| x >= k) {
                    Some(&task) => {
                        Err(girl_traits::Error::TaskOutOfRange { task, tasks: k }.into())
                    }
                    None => Ok(()),
                }
            }
        }
    }

    /// Checks observations against the config; returns `(B, T)`.
    pub fn check_obs(&self, obs: &Observations) -> Result<(usize, usize)> {
        let c = &self.cfg;
        let bt = match (&obs.state, &obs.pixels) {
            (Some(s), _) => (
                s.dims().first().copied().unwrap_or(0),
                s.dims().get(1).copied().unwrap_or(0),
            ),
            (None, Some(p)) => (
                p.dims().first().copied().unwrap_or(0),
                p.dims().get(1).copied().unwrap_or(0),
            ),
            (None, None) => return Err(invalid("observations", "none given")),
        };
        if bt.0 == 0 || bt.1 == 0 {
            return Err(invalid("observations", "empty batch (B or T is 0)"));
        }
        match (c.obs.state_dim, &obs.state) {
            (Some(ds), Some(s)) => check_dims("state observations", s, &[bt.0, bt.1, ds])?,
            (None, None) => {}
            (Some(_), None) => {
                return Err(invalid(
                    "state observations",
                    "missing: the config observes states",
                ))
            }
            (None, Some(_)) => {
                return Err(invalid(
                    "state observations",
                    "given, but the config observes no states",
                ))
            }
        }
        match (c.obs.pixels, &obs.pixels) {
            (Some(p), Some(x)) => check_dims(
                "pixel observations",
                x,
                &[bt.0, bt.1, p.channels, p.size, p.size],
            )?,
            (None, None) => {}
            (Some(_), None) => {
                return Err(invalid(
                    "pixel observations",
                    "missing: the config observes pixels",
                ))
            }
            (None, Some(_)) => {
                return Err(invalid(
                    "pixel observations",
                    "given, but the config observes no pixels",
                ))
            }
        }
        Ok(bt)
    }

    /// Pixels `[B, T, C, H, W]` in `[0, 1]` → centred NHWC `[B·T, H, W, C]` (encoder input and
    /// decoder target).
    pub(crate) fn pixels_nhwc(&self, pixels: &Tensor) -> Result<Tensor> {
        let (b, t, ch, h, w) = pixels.dims5()?;
        Ok(pixels
            .reshape((b * t, ch, h, w))?
            .permute((0, 2, 3, 1))?
            .affine(1.0, -0.5)?
            .contiguous()?)
    }

    /// The encoders' output for every position at once, `[B·T, embed_dim]`.
    pub fn embed(&self, obs: &Observations) -> Result<Tensor> {
        let (b, t) = self.check_obs(obs)?;
        let p = &self.params;
        let mut parts = Vec::with_capacity(2);
        if let (Some(enc), Some(s)) = (&p.enc_state, &obs.state) {
            parts.push(enc.fwd(&s.reshape((b * t, s.dim(2)?))?)?);
        }
        if let (Some(enc), Some(x)) = (&p.enc_cnn, &obs.pixels) {
            let mut y = self.pixels_nhwc(x)?;
            for conv in &enc.convs {
                y = conv2d_nhwc_act(&y, &conv.w, &conv.b, 2, 1, DenseAct::Elu)?;
            }
            let flat = y.reshape((b * t, y.elem_count() / (b * t)))?;
            parts.push(enc.mlp.fwd(&flat)?);
        }
        Ok(if parts.len() == 1 {
            parts.remove(0)
        } else {
            Tensor::cat(&parts, 1)?
        })
    }

    /// One GRU step `h_t = GRU(h_{t−1}, [z_{t−1}, a_{t−1}])`, gates from one matmul over
    /// `[z, a, h]` (Dreamer's cell: `r = σ(·)`, `ĥ = tanh(r ⊙ ·)`, `u = σ(· − 1)`,
    /// `h' = h + u ⊙ (ĥ − h)`).
    pub(crate) fn gru_step(&self, h: &Tensor, z: &Tensor, a: &Tensor) -> Result<Tensor> {
        let n = self.cfg.deter;
        let x = Tensor::cat(&[z, a, h], 1)?;
        let g = self.params.gru.fwd(&x)?;
        if girl_nn::runtime::fused_on(g.device()) && g.dtype() == DType::F32 {
            return Ok(crate::fused::cell::gru_cell_op(&g, h)?);
        }
        let r = sigmoid(&g.narrow(1, 0, n)?)?;
        let cand = (r * g.narrow(1, n, n)?)?.tanh()?;
        let u = sigmoid(&g.narrow(1, 2 * n, n)?.affine(1.0, -1.0)?)?;
        Ok((h + (u * (cand - h)?)?)?)
    }

    /// The posterior parameters at one step from `h` and the precomputed embedding part.
    fn posterior_step(&self, h: &Tensor, embed_part: &Tensor) -> Result<(Tensor, Tensor)> {
        let d = self.cfg.stoch;
        let hid = (self.params.post_h.fwd(h)? + embed_part)?.elu(1.0)?;
        let raw = self.params.post_out.fwd(&hid)?;
        Ok((
            raw.narrow(1, 0, d)?,
            std_from_raw(&raw.narrow(1, d, d)?, self.cfg.min_std)?,
        ))
    }

    /// The zero state of N trajectories.
    pub fn initial_state(&self, n: usize) -> Result<LatentState> {
        Ok(LatentState {
            h: Tensor::zeros((n, self.cfg.deter), DType::F32, &self.device)?,
            z: Tensor::zeros((n, self.cfg.stoch), DType::F32, &self.device)?,
        })
    }

    /// The posterior roll over B sequences of T steps (eq:posterior). The encoder runs once over
    /// all positions; only the GRU and the posterior head are sequential. At an episode start
    /// (`is_first`) the state and previous action are reset to zero.
    pub fn observe(
        &self,
        obs: &Observations,
        actions: &Tensor,
        is_first: &Tensor,
        noise: &mut Noise,
    ) -> Result<Posterior> {
        let (b, t) = self.check_obs(obs)?;
        check_dims("actions", actions, &[b, t, self.cfg.action_dim])?;
        check_dims("is_first", is_first, &[b, t])?;
        let embed = self.embed(obs)?;
        self.observe_embedded(&embed, actions, is_first, (b, t), noise)
    }

    pub(crate) fn observe_embedded(
        &self,
        embed: &Tensor,
        actions: &Tensor,
        is_first: &Tensor,
        bt: (usize, usize),
        noise: &mut Noise,
    ) -> Result<Posterior> {
        let path = if girl_nn::runtime::fused_on(&self.device) {
            RollPath::Fused
        } else {
            RollPath::Ops
        };
        self.observe_embedded_with(embed, actions, is_first, bt, noise, path)
    }

    /// [`Rssm::observe_embedded`] through the chosen implementation of the recurrence (both
    /// draw the same noise and compute the same function; the tests compare them).
    pub(crate) fn observe_embedded_with(
        &self,
        embed: &Tensor,
        actions: &Tensor,
        is_first: &Tensor,
        (b, t): (usize, usize),
        noise: &mut Noise,
        path: RollPath,
    ) -> Result<Posterior> {
        if path == RollPath::Fused {
            return self.observe_fused(embed, actions, is_first, (b, t), noise);
        }
        let d = self.cfg.stoch;
        // the embedding's share of the posterior's first layer, for every position at once
        let e_part = self
            .params
            .post_e
            .fwd(embed)?
            .reshape((b, t, self.cfg.hidden))?;
        let keep = is_first.affine(-1.0, 1.0)?.unsqueeze(2)?; // [B, T, 1]
        let eps = noise.randn((b, t, d), DType::F32, &self.device)?;
        let mut state = self.initial_state(b)?;
        let (mut hs, mut means, mut stds, mut zs) = (
            Vec::with_capacity(t),
            Vec::with_capacity(t),
            Vec::with_capacity(t),
            Vec::with_capacity(t),
        );
        for i in 0..t {
            let k = keep.narrow(1, i, 1)?.squeeze(1)?;
            let a = actions.narrow(1, i, 1)?.squeeze(1)?.broadcast_mul(&k)?;
            let h = self.gru_step(&state.h.broadcast_mul(&k)?, &state.z.broadcast_mul(&k)?, &a)?;
            let (mean, std) = self.posterior_step(&h, &e_part.narrow(1, i, 1)?.squeeze(1)?)?;
            let z = (&mean + (&std * eps.narrow(1, i, 1)?.squeeze(1)?)?)?;
            hs.push(h.clone());
            means.push(mean);
            stds.push(std);
            zs.push(z.clone());
            state = LatentState { h, z };
        }
        Ok(Posterior {
            h: Tensor::stack(&hs, 1)?,
            z: Tensor::stack(&zs, 1)?,
            dist: DiagGaussian::new(Tensor::stack(&means, 1)?, Tensor::stack(&stds, 1)?)?,
        })
    }

    /// The recurrence as one fused CPU op ([`crate::fused::recur`]); everything that does not depend on
    /// the recurrence is computed here for all positions at once, with candle ops.
    fn observe_fused(
        &self,
        embed: &Tensor,
        actions: &Tensor,
        is_first: &Tensor,
        (b, t): (usize, usize),
        noise: &mut Noise,
    ) -> Result<Posterior> {
        let c = &self.cfg;
        let p = &self.params;
        let (n, d, a_dim) = (c.deter, c.stoch, c.action_dim);
        let keep = is_first.affine(-1.0, 1.0)?.unsqueeze(2)?; // [B, T, 1]
        let eps = noise.randn((b, t, d), DType::F32, &self.device)?;
        let zeros = |len: usize| Tensor::zeros(len, DType::F32, &self.device);
        let bias = |l: &crate::params::Linear, len: usize| match &l.b {
            Some(b) => Ok(b.clone()),
            None => zeros(len),
        };
        let weights = Tensor::cat(
            &[
                p.gru.w.flatten_all()?,
                bias(&p.gru, 3 * n)?,
                p.post_h.w.flatten_all()?,
                bias(&p.post_h, c.hidden)?,
                p.post_out.w.flatten_all()?,
                bias(&p.post_out, 2 * d)?,
            ],
            0,
        )?;
        // the embedding's share of the posterior's first layer, for every position at once
        let embed_term = p.post_e.fwd(embed)?.reshape((b, t, c.hidden))?;
        let data = Tensor::cat(&[eps, keep, actions.clone()], 2)?.contiguous()?;
        let dims = crate::fused::recur::Dims {
            b,
            t,
            n,
            d,
            a: a_dim,
            hid: c.hidden,
        };
        let out = weights.apply_op3(
            &embed_term.contiguous()?,
            &data,
            crate::fused::recur::PosteriorRoll::new(dims, c.min_std),
        )?;
        Ok(Posterior {
            h: out.narrow(2, 0, n)?,
            z: out.narrow(2, n, d)?,
            dist: DiagGaussian::new(out.narrow(2, n + d, d)?, out.narrow(2, n + 2 * d, d)?)?,
        })
    }

    /// One filtering step for acting: from the state after `o_{t−1}`, the action `a_{t−1}`
    /// `[N, A]` and the observation `o_t` (`[N, 1, ...]` fields), the posterior state at t.
    /// `is_first` `[N]` resets the state and the action to zero, as in [`Rssm::observe`].
    pub fn observe_step(
        &self,
        prev: &LatentState,
        action: &Tensor,
        obs: &Observations,
        is_first: &Tensor,
        noise: &mut Noise,
    ) -> Result<LatentState> {
        let (n, t) = self.check_obs(obs)?;
        if t != 1 {
            return Err(shape("observe_step observations", [n, 1], [n, t]));
        }
        check_dims("action", action, &[n, self.cfg.action_dim])?;
        check_dims("is_first", is_first, &[n])?;
        check_dims("previous h", &prev.h, &[n, self.cfg.deter])?;
        let embed = self.embed(obs)?;
        let e_part = self
            .params
            .post_e
            .fwd(&embed)?
            .reshape((n, self.cfg.hidden))?;
        let keep = is_first.affine(-1.0, 1.0)?.unsqueeze(1)?;
        let h = self.gru_step(
            &prev.h.broadcast_mul(&keep)?,
            &prev.z.broadcast_mul(&keep)?,
            &action.broadcast_mul(&keep)?,
        )?;
        let (mean, std) = self.posterior_step(&h, &e_part)?;
        let eps = noise.randn((n, self.cfg.stoch), DType::F32, &self.device)?;
        Ok(LatentState {
            h,
            z: (&mean + (&std * eps)?)?,
        })
    }

    /// The conditioning vector `c' = [c, e_task]` for N positions: `c` `[N, d_g]`, `task_of`
    /// the task of each position (required iff the config embeds tasks).
    pub fn condition(&self, c: &Tensor, task_of: Option<&[usize]>) -> Result<Tensor> {
        let n = c.dim(0)?;
        self.check_tasks(task_of, n)?;
        let Some(ts) = task_of else {
            return Ok(c.clone());
        };
        let k = self.cfg.tasks;
        let mut onehot = vec![0f32; n * k];
        for (i, &task) in ts.iter().enumerate() {
            onehot[i * k + task] = 1.0;
        }
        let e = Tensor::from_vec(onehot, (n, k), c.device())?;
        Ok(Tensor::cat(&[c, &e], 1)?)
    }
}
