//! `Agent::update`, in the three steps of one training iteration, marked as DreamerV3's
//! `Agent.loss` marks its sections: the world-model step (eq:full with β from the trust region,
//! then the trust region reads the batch's Δ, EIG and RPL), imagination (H steps from every
//! posterior state, rewards + α·EIG), and the behaviour step (actor and critic on the imagined
//! trajectory).

use candle_core::{DType, Tensor};
use girl_nn::clip_grad_norm;
use girl_rssm::{LatentState, LossMetrics};
use girl_traits::{eig, Error as TraitsError, Metrics, TrustRegion};

use super::{one_hot, Agent};
use crate::actor_critic::{ActorGrad, Trajectory};
use crate::batch::{grounder_batch, observations, sequence_batch};
use crate::replay::Batch;
use crate::{Error, Result};

/// What the world-model step hands to imagination and to the metrics.
struct WorldModelStep {
    /// The posterior states of every batch position, detached: imagination starts there.
    start: LatentState,
    /// The task of every start state (multi-task runs).
    task_of: Option<Vec<usize>>,
    /// The loss's terms.
    loss: LossMetrics,
    /// The grounder's own loss, when it has one.
    grounder_loss: Option<f64>,
    /// The world model's gradient norm before clipping.
    grad_norm: f64,
}

impl Agent {
    /// One update on a replay batch at env step `env_step`: the world-model step, imagination,
    /// the behaviour step. A non-finite loss is an error and nothing is changed.
    pub fn update(&mut self, batch: &Batch, env_step: u64) -> Result<Metrics> {
        let clock = std::time::Instant::now();
        // a GPU runs ahead of the host: each phase's clock reads after its kernels finished
        let dev = self.wm.device().clone();
        let sync = || -> Result<()> {
            if !dev.is_cpu() {
                dev.synchronize()?;
            }
            Ok(())
        };
        // --- world model -------------------------------------------------------------------
        let wm = self.world_model_step(batch, env_step)?;
        sync()?;
        let t_wm = clock.elapsed().as_secs_f64();
        // --- imagination -------------------------------------------------------------------
        let (traj, bonus) = self.imagine_from(&wm)?;
        sync()?;
        let t_imag = clock.elapsed().as_secs_f64() - t_wm;
        // --- behaviour ---------------------------------------------------------------------
        let mut m = self.ac.update(&traj)?;
        sync()?;
        let t_ac = clock.elapsed().as_secs_f64() - t_wm - t_imag;
        m.insert("time_wm_ms".into(), 1e3 * t_wm);
        m.insert("time_imagine_ms".into(), 1e3 * t_imag);
        m.insert("time_actor_critic_ms".into(), 1e3 * t_ac);
        m.insert(
            "intrinsic_eig".into(),
            bonus.to_dtype(DType::F64)?.mean_all()?.to_scalar::<f64>()?,
        );
        self.insert_update_metrics(&mut m, &wm)?;
        Ok(m)
    }

    /// The batch normalised by the state normaliser, observed by the world model and grounded;
    /// one Adam step on eq:full (plus the grounder's own loss), then the trust region's update.
    fn world_model_step(&mut self, batch: &Batch, env_step: u64) -> Result<WorldModelStep> {
        let dev = self.wm.device().clone();
        let batch = self.normalised_batch(batch);
        let batch = &*batch;
        let obs = observations(batch, &self.layout, &dev)?;
        let input = grounder_batch(self.grounder.as_ref(), batch, &obs, &self.layout, &dev)?;
        let shared = match self.grounder.training() {
            Some(t) => t.ground_with_loss(&input, &mut self.noise)?,
            None => None,
        };
        let (c, aux) = match shared {
            Some((c, loss)) => (c, Some(loss)),
            None => {
                let c = self.grounder.ground(&input)?;
                let aux = match self.grounder.training() {
                    Some(t) => t.aux_loss(&input, &mut self.noise)?,
                    None => None,
                };
                (c, aux)
            }
        };
        let c = c.reshape((batch.batch, batch.seq, self.grounder.dim()))?;
        let seq = sequence_batch(batch, &self.layout, obs, c, self.multitask(), &dev)?;
        let loss = self.wm.loss(&seq, &self.trust, env_step, &mut self.noise)?;
        let lm = loss.metrics(self.wm.config().loss.consistency)?;
        let aux_value = aux
            .as_ref()
            .map(|a| a.to_dtype(DType::F64).and_then(|a| a.to_scalar::<f64>()))
            .transpose()?;
        for (what, v) in [
            ("world-model loss", Some(lm.total)),
            ("grounder loss", aux_value),
        ] {
            if let Some(v) = v.filter(|v| !v.is_finite()) {
                return Err(Error::NonFiniteLoss {
                    what: what.into(),
                    value: v,
                });
            }
        }
        let total = match &aux {
            Some(a) => (&loss.total + a)?,
            None => loss.total.clone(),
        };
        let mut grads = total.backward()?;
        let wm_vars = self.wm_opt.vars();
        let grad_norm = clip_grad_norm(&mut grads, &wm_vars, self.cfg.wm_grad_clip)?;
        // a non-finite gradient stops the update before the world model, the grounder or the
        // trust region is stepped
        if !grad_norm.is_finite() {
            return Err(Error::NonFiniteLoss {
                what: "world-model gradient norm".into(),
                value: grad_norm,
            });
        }
        self.wm_opt.step(&grads)?;
        if let Some(t) = self.grounder.training_mut() {
            t.step_own(&grads)?;
            t.after_update(env_step, aux_value)?;
        }
        match &loss.per_task {
            Some(per) => {
                for (task, s) in per.iter().enumerate() {
                    if let Some(s) = s {
                        self.trust.update(task, s)?;
                    }
                }
            }
            None => self.trust.update(0, &loss.stats)?,
        }
        let start = loss.posterior.flat_states()?;
        let t = batch.seq;
        Ok(WorldModelStep {
            start: LatentState {
                h: start.h.detach(),
                z: start.z.detach(),
            },
            task_of: seq
                .tasks
                .as_ref()
                .map(|ts| ts.iter().flat_map(|&k| std::iter::repeat_n(k, t)).collect()),
            loss: lm,
            grounder_loss: aux_value,
            grad_norm,
        })
    }

    /// H imagined steps from every start state with the actor's samples and ĉ = Ψ(h): the
    /// time-major trajectory the actor–critic reads (rewards + α·EIG of the ensemble along it)
    /// and the EIG bonus `[H, N]`.
    fn imagine_from(&mut self, wm: &WorldModelStep) -> Result<(Trajectory, Tensor)> {
        let dev = self.wm.device().clone();
        let onehot = match &wm.task_of {
            Some(ts) => Some(one_hot(ts, self.tasks, &dev)?),
            None => None,
        };
        let h = self.cfg.horizon;
        let (mut entropies, mut draws) = (Vec::with_capacity(h), Vec::with_capacity(h));
        let (ac, pnoise) = (&self.ac, &mut self.policy_noise);
        // the actor's gradients flow through the dynamics to its actions, never into the
        // world model's weights (only the actor is stepped): a detached view skips their
        // weight gradients. The score-function loss rebuilds its actions from the draws on the
        // detached states, so there the actions are detached too and imagination records no
        // graph at all (the same values either way)
        let through_dynamics = ac.config().actor_grad == ActorGrad::Dynamics;
        let model = self.wm.detached()?;
        let imag = model.imagine(
            &wm.start,
            wm.task_of.as_deref(),
            h,
            |feat| {
                let (a, ent, eps) = ac
                    .act_sample(feat, onehot.as_ref(), pnoise)
                    .map_err(|e| girl_rssm::Error::from(TraitsError::external("actor", e)))?;
                entropies.push(ent);
                draws.push(eps);
                Ok(if through_dynamics { a } else { a.detach() })
            },
            &mut self.noise,
        )?;
        let n = wm.start.h.dim(0)?;
        let feat = imag.feat()?; // [H+1, N, F]
        let next = feat.narrow(0, 1, h)?.reshape((h * n, feat.dim(2)?))?;
        let reward = model.reward(&next)?.reshape((h, n))?;
        let cont = model.continue_prob(&next)?.reshape((h, n))?;
        let bonus = eig(
            &imag.members.detach(),
            self.cfg.intrinsic_eig,
            &mut self.noise,
        )?; // [H, N]
        let rewards = (reward + (bonus.detach() * self.cfg.intrinsic)?)?;
        let traj = Trajectory {
            feats: feat,
            rewards,
            continues: cont,
            entropies: Tensor::stack(&entropies, 0)?,
            eps: Some(Tensor::stack(&draws, 0)?),
            tasks: onehot,
        };
        Ok((traj, bonus))
    }

    /// The world-model step's metrics and the trust region's β and δ per task (at most 16).
    fn insert_update_metrics(&self, m: &mut Metrics, wm: &WorldModelStep) -> Result<()> {
        if let Some(a) = wm.grounder_loss {
            m.insert("grounder_loss".into(), a);
        }
        let lm = &wm.loss;
        for (k, v) in [
            ("wm_total", lm.total),
            ("wm_recon", lm.recon),
            ("wm_reward", lm.reward),
            ("wm_continue", lm.continuation),
            ("drift", lm.drift),
            ("consistency", lm.consistency),
            ("semantic", lm.semantic),
            ("eig", lm.eig),
            ("rpl", lm.rpl),
            ("wm_grad_norm", wm.grad_norm),
        ] {
            m.insert(k.into(), v);
        }
        for task in 0..self.tasks.min(16) {
            let suffix = if self.tasks > 1 {
                format!("_{task}")
            } else {
                String::new()
            };
            m.insert(format!("beta{suffix}"), self.trust.beta(task)?);
            if let Some(d) = self.trust.delta(task)? {
                m.insert(format!("delta{suffix}"), d);
            }
        }
        Ok(())
    }
}
