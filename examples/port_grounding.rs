//! GIRL's grounding carried over to a different model-based algorithm: a compact TD-MPC agent
//! (Hansen, Wang & Su, 2022) that trains with the paper's cross-modal consistency loss
//! `L_cm = ‖f_ψ(z) − sg(c)‖²` (eq:cm_loss) next to its own objective.
//!
//! * TD-MPC: an MLP encoder `z = h_θ(s)`, latent dynamics `z' = d(z, a)`, a reward head
//!   `R(z, a)` and a value head `V(z)`, trained over a horizon of H = 5 with TD-MPC's
//!   latent-consistency, reward and TD-value losses (targets from EMA copies of encoder and
//!   value), and acting by MPPI in latent space.
//! * GIRL: any [`Grounder`] supplies `c_t` for the real observation at every step of the
//!   training horizon, and a projector `f_ψ` (two layers, 128 hidden, as the paper's) ties the
//!   *predicted* latents `z_t = d(…d(h_θ(s_0), a_0)…)` to it (on 16 of each batch's 128
//!   sub-trajectories, which bounds the MSAE's cost on a CPU). The grounder's own loss
//!   ([`girl_traits::GrounderTraining::aux_loss`]) and variables ([`Grounder::vars`]) train in the same optimiser.
//!   `--grounder msae` is ProprioGIRL's masked state autoencoder (briefly pretrained on the
//!   random prefill, as the paper pretrains it on random-policy windows), `--grounder constant`
//!   is GIRL-NoGround. Planning never calls the grounder: it only shapes the latent space.
//!
//! The task is the native rapier3d `native/reach` (no Python). The run prints one line per
//! episode and ends with a JSON summary: the mean greedy return of the trained planner and of
//! a random policy on the same three evaluation seeds, and `L_cm` over the last episode.
//! Everything is seeded: a run is reproducible bit for bit (also across thread counts).
//!
//! `cargo run --release --example port_grounding -- --steps 3000 --seed 0 --grounder msae`
//!
//! More in `docs/port_grounding.md`.

use std::time::Instant;

use anyhow::{anyhow, bail, ensure, Result};
use candle_core::{DType, Device, Tensor, Var, D};
use clap::{Parser, ValueEnum};
use girl_envs::EnvOptions;
use girl_grounding::nn::{linear, Linear};
use girl_grounding::{ConstantConfig, GrounderConfig, MsaeConfig, PretrainConfig, WindowDataset};
use girl_nn::{clip_grad_norm, Adam, AdamParams};
use girl_traits::{BoxSpace, Env, Grounder, GrounderInput, Noise, ObsBatch, Observation};
use rand::Rng;

// ---------------------------------------------------------------------------------------------
// Hyper-parameters (TD-MPC's where it has one, scaled down for two CPU cores).
// ---------------------------------------------------------------------------------------------

/// Random-policy episodes before planning starts.
const PREFILL_EPISODES: usize = 4;
/// Latent width.
const LATENT: usize = 32;
/// Hidden width of every MLP.
const HIDDEN: usize = 128;
/// Hidden width of the consistency projector `f_ψ` (the paper's 128).
const PROJECTOR_HIDDEN: usize = 128;
/// Grounding dimension `d_g`.
const D_G: usize = 32;
/// Training and planning horizon H.
const HORIZON: usize = 5;
/// Sub-trajectories per update.
const BATCH: usize = 128;
/// Of those, how many also carry `L_cm` and the grounder's own loss (bounds the MSAE's cost
/// on a CPU: it grounds `GROUND_BATCH·(H+1)` windows of 16 states per update).
const GROUND_BATCH: usize = 16;
/// Discount.
const GAMMA: f64 = 0.95;
/// Temporal weight ρ^t of the loss at horizon step t.
const RHO: f64 = 0.5;
/// EMA rate of the target encoder and value.
const TAU: f64 = 0.01;
/// Adam's learning rate.
const LR: f64 = 1e-3;
/// Gradient clipping by global norm.
const MAX_GRAD_NORM: f64 = 10.0;
/// Weight of TD-MPC's latent consistency `‖d(z_t, a_t) − sg(h_θ̄(s_{t+1}))‖²`.
const W_LATENT: f64 = 2.0;
/// Weight of the reward loss.
const W_REWARD: f64 = 0.5;
/// Weight of the TD value loss.
const W_VALUE: f64 = 0.1;
/// μ, the weight of GIRL's `L_cm` (girl-rssm's default).
const MU_CM: f64 = 0.1;
/// Weight of the grounder's own loss.
const W_AUX: f64 = 1.0;
/// Gradient updates when planning starts (on the prefill), then one per env step.
const WARMUP_UPDATES: usize = 100;
/// MSAE pretraining steps on the prefill windows.
const MSAE_PRETRAIN_STEPS: usize = 200;
/// MPPI: sampled action sequences per iteration.
const SAMPLES: usize = 128;
/// MPPI: elites whose softmax-weighted mean becomes the new plan.
const ELITES: usize = 16;
/// MPPI: refinement iterations per env step.
const ITERATIONS: usize = 4;
/// MPPI: softmax temperature on the elites' returns.
const TEMPERATURE: f64 = 0.5;
/// MPPI: weight kept on the previous mean.
const MOMENTUM: f32 = 0.1;
/// MPPI: bounds of the sampling std.
const MIN_STD: f32 = 0.05;
/// MPPI: initial (and largest) sampling std.
const MAX_STD: f32 = 2.0;
/// Greedy evaluation episodes (the random policy gets the same seeds).
const EVAL_EPISODES: usize = 3;

/// Command line.
#[derive(Parser, Debug)]
#[command(about = "TD-MPC with GIRL's grounding consistency loss on native/reach")]
struct Args {
    /// Environment steps in total, the random prefill (4 episodes, 600 steps) included.
    #[arg(long, default_value_t = 3000)]
    steps: usize,
    /// Seed of the networks, every noise stream and the env resets.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Which GIRL grounder gives `c_t`.
    #[arg(long, value_enum, default_value_t = GrounderKind::Msae)]
    grounder: GrounderKind,
}

/// The grounders this example offers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum GrounderKind {
    /// ProprioGIRL's masked state autoencoder over windows of 16 states.
    Msae,
    /// GIRL-NoGround: a constant `c`.
    Constant,
}

// ---------------------------------------------------------------------------------------------
// The algorithm, top to bottom.
// ---------------------------------------------------------------------------------------------

fn main() -> Result<()> {
    girl_nn::runtime::configure()?;
    let args = Args::parse();
    // The tensors here are tiny: candle's thread pool costs more than it gains (on two cores,
    // one thread runs this twice as fast as two). Set RAYON_NUM_THREADS to override; the
    // results do not depend on it.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let start = Instant::now();
    let dev = Device::Cpu;
    let seed = args.seed;
    // Independent seeded streams: initialisation, acting (random prefill and MPPI), replay
    // sampling, the grounder's masks, and the two evaluations.
    let stream = |k: u64| Noise::new(seed.wrapping_mul(16).wrapping_add(k));
    let (mut init_noise, mut act_noise) = (stream(0), stream(1));
    let (mut eval_noise, mut random_noise) = (stream(4), stream(5));
    let train_seed = |ep: usize| seed.wrapping_mul(100_000).wrapping_add(ep as u64);
    let eval_seed = |k: usize| train_seed(90_000 + k);

    let mut env = girl_envs::make("native/reach", &EnvOptions::default())?;
    let ds = env
        .observation_space()
        .state
        .as_ref()
        .map(|s| s.dim())
        .ok_or_else(|| anyhow!("native/reach has no state observation"))?;
    let space = env.action_space().clone();
    let da = space.dim();
    let prefill_steps = PREFILL_EPISODES * env.max_episode_steps().unwrap_or(150);
    ensure!(
        args.steps >= prefill_steps,
        "--steps must cover the random prefill ({prefill_steps} steps)"
    );

    // 1. Random prefill.
    let mut replay = Replay::new(ds);
    let (mut episodes, mut env_step) = (0usize, 0usize);
    for _ in 0..PREFILL_EPISODES {
        let (obs, _) = env.reset(Some(train_seed(episodes)))?;
        replay.begin(state_of(&obs)?);
        let mut ret = 0.0;
        loop {
            let a = space.sample(act_noise.rng());
            let step = env.step(&a)?;
            ret += step.reward;
            replay.push(a, step.reward as f32, state_of(&step.obs)?);
            env_step += 1;
            if step.done() {
                break;
            }
        }
        println!("episode {episodes:3}  return {ret:7.2}  (random prefill)");
        episodes += 1;
    }

    // 2. The grounder and the TD-MPC model; one optimiser trains both.
    let mut grounder_noise = stream(3);
    let (grounder_cfg, mut grounder) =
        build_grounder(args.grounder, ds, &replay, seed, &mut grounder_noise, &dev)?;
    println!("grounder {}", serde_json::to_string(&grounder_cfg)?);
    let model = TdMpc::new(&mut init_noise, &replay, da, grounder.dim(), &dev)?;
    let mut learner = Learner::new(&model, grounder.as_ref(), stream(2), grounder_noise)?;
    for _ in 0..WARMUP_UPDATES {
        learner.update(&model, grounder.as_mut(), &replay, env_step, &dev)?;
    }

    // 3. Plan with MPPI in latent space; one update per env step.
    let mut planner = Mppi::new(&space);
    let mut last_cm = f64::NAN;
    let (mut plan_s, mut update_s) = (0.0, 0.0);
    while env_step < args.steps {
        let (obs, _) = env.reset(Some(train_seed(episodes)))?;
        replay.begin(state_of(&obs)?);
        planner.reset();
        let (mut ret, mut done) = (0.0, false);
        let (mut cm, mut latent, mut reward, mut value) = (vec![], vec![], vec![], vec![]);
        while !done && env_step < args.steps {
            let t0 = Instant::now();
            let a = planner.act(&model, replay.last_state(), true, &mut act_noise, &dev)?;
            plan_s += t0.elapsed().as_secs_f64();
            let step = env.step(&a)?;
            ret += step.reward;
            done = step.done();
            replay.push(a, step.reward as f32, state_of(&step.obs)?);
            env_step += 1;
            let t0 = Instant::now();
            let l = learner.update(&model, grounder.as_mut(), &replay, env_step, &dev)?;
            update_s += t0.elapsed().as_secs_f64();
            cm.push(l.cm);
            latent.push(l.latent);
            reward.push(l.reward);
            value.push(l.value);
        }
        last_cm = mean(&cm);
        println!(
            "episode {episodes:3}  return {ret:7.2}  l_cm {last_cm:.4}  latent {:.4}  reward {:.4}  \
             value {:.4}  ({:.0} s){}",
            mean(&latent),
            mean(&reward),
            mean(&value),
            start.elapsed().as_secs_f64(),
            if done { "" } else { "  cut by --steps" }
        );
        episodes += 1;
    }

    // 4. Greedy planner against a random policy, on the same evaluation seeds.
    let mut final_returns = Vec::new();
    let mut random_returns = Vec::new();
    for k in 0..EVAL_EPISODES {
        planner.reset();
        final_returns.push(episode_return(env.as_mut(), eval_seed(k), |s| {
            planner.act(&model, s, false, &mut eval_noise, &dev)
        })?);
        random_returns.push(episode_return(env.as_mut(), eval_seed(k), |_| {
            Ok(space.sample(random_noise.rng()))
        })?);
    }
    println!("eval returns: planner {final_returns:.2?}, random {random_returns:.2?}");
    let summary = serde_json::json!({
        "episodes": episodes,
        "final_return": mean(&final_returns),
        "random_return": mean(&random_returns),
        "l_cm": last_cm,
        "grounder": format!("{:?}", args.grounder).to_lowercase(),
        "steps": env_step,
        "seed": seed,
        "wall_s": start.elapsed().as_secs_f64(),
        "plan_s": plan_s,
        "update_s": update_s,
    });
    println!("{summary}");
    Ok(())
}

/// The grounder named on the command line, as a [`GrounderConfig`] (printed, so that the run
/// says what it used) and built. The MSAE is first pretrained on the prefill's windows.
fn build_grounder(
    kind: GrounderKind,
    ds: usize,
    replay: &Replay,
    seed: u64,
    noise: &mut Noise,
    dev: &Device,
) -> Result<(GrounderConfig, Box<dyn Grounder>)> {
    Ok(match kind {
        GrounderKind::Constant => {
            let cfg = GrounderConfig::Constant(ConstantConfig {
                d_g: D_G,
                seed,
                ..ConstantConfig::default()
            });
            let g = cfg.build(dev)?;
            (cfg, g)
        }
        GrounderKind::Msae => {
            let small = MsaeConfig::small(ds);
            let cfg = MsaeConfig {
                d_g: D_G,
                seed,
                pretrain: PretrainConfig {
                    steps: MSAE_PRETRAIN_STEPS,
                    log_every: MSAE_PRETRAIN_STEPS / 4,
                    ..small.pretrain.clone()
                },
                ..small
            };
            let g = cfg.build(dev)?;
            let data = WindowDataset::from_episodes(&replay.state_episodes(), cfg.window, dev)?;
            let report = g.pretrain(&data, &cfg.pretrain, noise)?;
            println!("MSAE pretraining loss {:.4?}", report.losses);
            (GrounderConfig::Msae(cfg), Box::new(g))
        }
    })
}

/// TD-MPC: encoder, latent dynamics, reward and value, EMA targets, and GIRL's projector `f_ψ`.
struct TdMpc {
    /// Per-dimension mean and std of the prefill's states; the encoders read `(s − μ)/σ`.
    state_mean: Tensor,
    state_std: Tensor,
    encoder: Mlp,
    dynamics: Mlp,
    reward: Mlp,
    value: Mlp,
    projector: Mlp,
    target_encoder: Mlp,
    target_value: Mlp,
}

impl TdMpc {
    fn new(
        noise: &mut Noise,
        replay: &Replay,
        da: usize,
        d_g: usize,
        dev: &Device,
    ) -> Result<Self> {
        let ds = replay.state_dim;
        let (state_mean, state_std) = replay.state_moments(dev)?;
        let encoder = Mlp::new(noise, &[ds, HIDDEN, HIDDEN, LATENT], dev)?;
        let value = Mlp::new(noise, &[LATENT, HIDDEN, HIDDEN, 1], dev)?;
        Ok(Self {
            state_mean,
            state_std,
            dynamics: Mlp::new(noise, &[LATENT + da, HIDDEN, HIDDEN, LATENT], dev)?,
            reward: Mlp::new(noise, &[LATENT + da, HIDDEN, HIDDEN, 1], dev)?,
            projector: Mlp::new(noise, &[LATENT, PROJECTOR_HIDDEN, d_g], dev)?,
            target_encoder: encoder.copy()?,
            target_value: value.copy()?,
            encoder,
            value,
        })
    }

    /// `z = h_θ(s)`.
    fn encode(&self, s: &Tensor) -> Result<Tensor> {
        self.encoder.forward(&self.normalise(s)?)
    }

    /// `z̄ = h_θ̄(s)`, the EMA encoder, without gradient.
    fn target_encode(&self, s: &Tensor) -> Result<Tensor> {
        Ok(self.target_encoder.forward(&self.normalise(s)?)?.detach())
    }

    fn normalise(&self, s: &Tensor) -> Result<Tensor> {
        Ok(s.broadcast_sub(&self.state_mean)?
            .broadcast_div(&self.state_std)?)
    }

    /// `z' = d(z, a)`.
    fn next(&self, z: &Tensor, a: &Tensor) -> Result<Tensor> {
        self.dynamics.forward(&Tensor::cat(&[z, a], D::Minus1)?)
    }

    /// `R(z, a)`, `[N]`.
    fn reward(&self, z: &Tensor, a: &Tensor) -> Result<Tensor> {
        Ok(self
            .reward
            .forward(&Tensor::cat(&[z, a], D::Minus1)?)?
            .squeeze(D::Minus1)?)
    }

    /// `V(z)`, `[N]`.
    fn value(&self, z: &Tensor) -> Result<Tensor> {
        Ok(self.value.forward(z)?.squeeze(D::Minus1)?)
    }

    /// What MPPI maximises: `Σ_t γ^t R(z_t, a_t) + γ^H V(z_H)` from `z` `[N, L]` along
    /// `actions` `[H, N, A]`, `[N]`.
    fn imagined_return(&self, z: &Tensor, actions: &Tensor) -> Result<Tensor> {
        let mut z = z.clone();
        let mut g = Tensor::zeros(z.dim(0)?, DType::F32, z.device())?;
        let mut discount = 1.0;
        for t in 0..actions.dim(0)? {
            let a = actions.get(t)?;
            g = (g + (self.reward(&z, &a)? * discount)?)?;
            z = self.next(&z, &a)?;
            discount *= GAMMA;
        }
        Ok((g + (self.value(&z)? * discount)?)?)
    }

    /// The trained variables by name (the targets follow by EMA and are not among them).
    fn named_vars(&self) -> Vec<(String, Var)> {
        [
            ("encoder", &self.encoder),
            ("dynamics", &self.dynamics),
            ("reward", &self.reward),
            ("value", &self.value),
            ("projector", &self.projector),
        ]
        .into_iter()
        .flat_map(|(name, mlp)| mlp.named(name))
        .collect()
    }

    /// `θ̄ ← (1 − τ)θ̄ + τθ` for the target encoder and value.
    fn update_targets(&self) -> Result<()> {
        self.target_encoder.ema_toward(&self.encoder, TAU)?;
        self.target_value.ema_toward(&self.value, TAU)
    }
}

/// The scalars of one update.
struct Losses {
    /// TD-MPC's latent consistency.
    latent: f64,
    /// Reward regression.
    reward: f64,
    /// TD value regression.
    value: f64,
    /// GIRL's `L_cm`, averaged over the horizon's ρ-weighted steps.
    cm: f64,
}

/// Adam over the model's and the grounder's variables, and the streams updates draw from.
struct Learner {
    opt: Adam,
    vars: Vec<Var>,
    sample_noise: Noise,
    mask_noise: Noise,
}

impl Learner {
    fn new(model: &TdMpc, grounder: &dyn Grounder, sample: Noise, mask: Noise) -> Result<Self> {
        let mut named = model.named_vars();
        named.extend(grounder.indexed_vars("grounder."));
        let vars = named.iter().map(|(_, v)| v.clone()).collect();
        Ok(Self {
            opt: Adam::new(named, AdamParams::with_lr(LR))?,
            vars,
            sample_noise: sample,
            mask_noise: mask,
        })
    }

    /// One gradient step on TD-MPC's objective plus `μ·L_cm` and the grounder's own loss,
    /// over `BATCH` sub-trajectories of `HORIZON` steps.
    fn update(
        &mut self,
        model: &TdMpc,
        grounder: &mut dyn Grounder,
        replay: &Replay,
        env_step: usize,
        dev: &Device,
    ) -> Result<Losses> {
        let starts = replay.sample(BATCH, &mut self.sample_noise);
        let b = starts.len();
        let (states, actions, rewards) = replay.batch(&starts, dev)?; // [H+1, B, ds], [H, B, A], [H, B]

        // Targets, all without gradient: EMA latents of the real next states, TD values
        // `r_t + γ V̄(z̄_{t+1})`, and the grounding vectors c_t of the real observations.
        let flat = states.flatten_to(1)?;
        let z_tgt = model.target_encode(&flat)?;
        let v_tgt = model
            .target_value
            .forward(&z_tgt)?
            .reshape((HORIZON + 1, b))?;
        let z_tgt = z_tgt.reshape((HORIZON + 1, b, LATENT))?;
        let v_tgt = (&rewards + (v_tgt.narrow(0, 1, HORIZON)? * GAMMA)?)?.detach();
        let g = GROUND_BATCH.min(b);
        let positions: Vec<(usize, usize)> = (0..=HORIZON)
            .flat_map(|t| starts[..g].iter().map(move |&(e, s)| (e, s + t)))
            .collect();
        let obs = replay.obs(&positions, grounder.input(), dev)?;
        let c = grounder
            .ground(&obs)?
            .detach() // sg(c)
            .reshape((HORIZON + 1, g, grounder.dim()))?;

        // Unroll the dynamics from the encoded first state; every predicted latent is tied to
        // the next real latent (TD-MPC) and, for the first `g` rows, to the grounding of that
        // real step (GIRL).
        let scalar = |x: f64| Tensor::new(x as f32, dev);
        let (mut l_latent, mut l_reward, mut l_value, mut l_cm) =
            (scalar(0.0)?, scalar(0.0)?, scalar(0.0)?, scalar(0.0)?);
        let mut z = model.encode(&states.get(0)?)?;
        for t in 0..=HORIZON {
            let w = RHO.powi(t as i32);
            let cm = (model.projector.forward(&z.narrow(0, 0, g)?)? - c.get(t)?)?
                .sqr()?
                .sum(D::Minus1)?
                .mean_all()?;
            l_cm = (l_cm + (cm * w)?)?;
            if t == HORIZON {
                break;
            }
            let a = actions.get(t)?;
            let r = (model.reward(&z, &a)? - rewards.get(t)?)?
                .sqr()?
                .mean_all()?;
            let v = (model.value(&z)? - v_tgt.get(t)?)?.sqr()?.mean_all()?;
            z = model.next(&z, &a)?;
            let lat = (&z - z_tgt.get(t + 1)?)?.sqr()?.mean_all()?;
            l_reward = (l_reward + (r * w)?)?;
            l_value = (l_value + (v * w)?)?;
            l_latent = (l_latent + (lat * w)?)?;
        }
        let mut total = ((&l_latent * W_LATENT)?
            + (&l_reward * W_REWARD)?
            + (&l_value * W_VALUE)?
            + (&l_cm * MU_CM)?)?;
        // The grounder's own loss (the MSAE's masked reconstruction) on the windows that end
        // at the sub-trajectories' first steps.
        let aux = match grounder.training() {
            Some(t) => t.aux_loss(&first_rows(&obs, g)?, &mut self.mask_noise)?,
            None => None,
        };
        if let Some(aux) = &aux {
            total = (total + (aux * W_AUX)?)?;
        }

        let mut grads = total.backward()?;
        clip_grad_norm(&mut grads, &self.vars, MAX_GRAD_NORM)?;
        self.opt.step(&grads)?;
        model.update_targets()?;
        let aux = aux.map(|a| to_f64(&a)).transpose()?;
        if let Some(t) = grounder.training_mut() {
            t.after_update(env_step as u64, aux)?;
        }
        let horizon_weight: f64 = (0..=HORIZON).map(|t| RHO.powi(t as i32)).sum();
        Ok(Losses {
            latent: to_f64(&l_latent)?,
            reward: to_f64(&l_reward)?,
            value: to_f64(&l_value)?,
            cm: to_f64(&l_cm)? / horizon_weight,
        })
    }
}

/// MPPI over action sequences in latent space (TD-MPC's planner without its policy prior),
/// warm-started from the previous step's plan shifted by one.
struct Mppi {
    space: BoxSpace,
    /// The plan's mean, `[H·A]`, time-major.
    mean: Vec<f32>,
}

impl Mppi {
    fn new(space: &BoxSpace) -> Self {
        Self {
            space: space.clone(),
            mean: vec![0.0; HORIZON * space.dim()],
        }
    }

    /// Forgets the plan (at an episode start).
    fn reset(&mut self) {
        self.mean.fill(0.0);
    }

    /// The first action of the refined plan for state `s`; with `explore`, drawn from the
    /// final sampling distribution instead of its mean.
    fn act(
        &mut self,
        model: &TdMpc,
        s: &[f32],
        explore: bool,
        noise: &mut Noise,
        dev: &Device,
    ) -> Result<Vec<f32>> {
        let da = self.space.dim();
        let k = HORIZON * da;
        let clip = |x: f32, j: usize| x.clamp(self.space.low()[j % da], self.space.high()[j % da]);
        let z = model
            .encode(&Tensor::from_slice(s, (1, s.len()), dev)?)?
            .broadcast_as((SAMPLES, LATENT))?
            .contiguous()?;
        let mut mean = self.mean.clone();
        let mut std = vec![MAX_STD; k];
        for _ in 0..ITERATIONS {
            // Samples, time-major [H, N, A]: entry (t, n, i) at (t·N + n)·A + i.
            let eps = noise
                .randn(HORIZON * SAMPLES * da, DType::F32, dev)?
                .to_vec1::<f32>()?;
            let mut acts = vec![0f32; eps.len()];
            for t in 0..HORIZON {
                for n in 0..SAMPLES {
                    for i in 0..da {
                        let (j, at) = (t * da + i, (t * SAMPLES + n) * da + i);
                        acts[at] = clip(mean[j] + std[j] * eps[at], i);
                    }
                }
            }
            let actions = Tensor::from_slice(&acts, (HORIZON, SAMPLES, da), dev)?;
            let g = model.imagined_return(&z, &actions)?.to_vec1::<f32>()?;
            ensure!(
                g.iter().all(|x| x.is_finite()),
                "imagined return is not finite"
            );
            let mut order: Vec<usize> = (0..SAMPLES).collect();
            order.sort_by(|&a, &b| g[b].total_cmp(&g[a]).then(a.cmp(&b)));
            let elites = &order[..ELITES];
            let best = g[elites[0]];
            let mut w: Vec<f64> = elites
                .iter()
                .map(|&n| (TEMPERATURE * f64::from(g[n] - best)).exp())
                .collect();
            let total: f64 = w.iter().sum();
            w.iter_mut().for_each(|x| *x /= total);
            for t in 0..HORIZON {
                for i in 0..da {
                    let j = t * da + i;
                    let at = |n: usize| f64::from(acts[(t * SAMPLES + n) * da + i]);
                    let m: f64 = elites.iter().zip(&w).map(|(&n, w)| w * at(n)).sum();
                    let var: f64 = elites
                        .iter()
                        .zip(&w)
                        .map(|(&n, w)| w * (at(n) - m).powi(2))
                        .sum();
                    mean[j] = MOMENTUM * mean[j] + (1.0 - MOMENTUM) * m as f32;
                    std[j] = (var.sqrt() as f32).clamp(MIN_STD, MAX_STD);
                }
            }
        }
        let mut a: Vec<f32> = mean[..da].to_vec();
        if explore {
            let eps = noise.randn(da, DType::F32, dev)?.to_vec1::<f32>()?;
            for (i, x) in a.iter_mut().enumerate() {
                *x = clip(*x + std[i] * eps[i], i);
            }
        }
        // Warm start: the rest of this plan, then zeros.
        self.mean = mean[da..].iter().copied().chain(vec![0.0; da]).collect();
        Ok(a)
    }
}

// ---------------------------------------------------------------------------------------------
// Plumbing: layers, replay, episodes.
// ---------------------------------------------------------------------------------------------

/// A multilayer perceptron with ELU between its layers and a linear output.
struct Mlp {
    layers: Vec<Linear>,
}

impl Mlp {
    /// Layers of widths `dims[0] → dims[1] → …`, PyTorch's default initialisation.
    fn new(noise: &mut Noise, dims: &[usize], dev: &Device) -> Result<Self> {
        let layers = dims
            .windows(2)
            .map(|w| linear(noise, w[0], w[1], dev))
            .collect::<girl_grounding::Result<Vec<_>>>()?;
        Ok(Self { layers })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for (i, layer) in self.layers.iter().enumerate() {
            h = layer.fwd_ops(&h)?;
            if i + 1 < self.layers.len() {
                h = h.elu(1.0)?;
            }
        }
        Ok(h)
    }

    fn named(&self, prefix: &str) -> Vec<(String, Var)> {
        self.layers
            .iter()
            .enumerate()
            .flat_map(|(i, l)| l.named(&format!("{prefix}.{i}")))
            .collect()
    }

    /// A copy with variables of its own (a target network).
    fn copy(&self) -> Result<Self> {
        let var = |t: &Tensor| -> Result<Tensor> {
            Ok(Var::from_tensor(&t.copy()?)?.as_tensor().clone())
        };
        let layers = self
            .layers
            .iter()
            .map(|l| Ok(Linear::new(var(&l.w)?, l.b.as_ref().map(var).transpose()?)?))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { layers })
    }

    /// `self ← (1 − τ)·self + τ·online`.
    fn ema_toward(&self, online: &Self, tau: f64) -> Result<()> {
        for (t, o) in self.named("").iter().zip(online.named("")) {
            let mixed = ((t.1.as_tensor() * (1.0 - tau))? + (o.1.as_tensor() * tau)?)?;
            t.1.set(&mixed.detach())?;
        }
        Ok(())
    }
}

/// One stored episode: `states` has one entry more than `actions` and `rewards`.
struct Episode {
    states: Vec<Vec<f32>>,
    actions: Vec<Vec<f32>>,
    rewards: Vec<f32>,
}

/// Every transition collected, by episode, and the starts `(episode, t)` of the
/// `HORIZON`-step sub-trajectories that lie inside one episode.
struct Replay {
    state_dim: usize,
    episodes: Vec<Episode>,
    starts: Vec<(usize, usize)>,
}

impl Replay {
    fn new(state_dim: usize) -> Self {
        Self {
            state_dim,
            episodes: Vec::new(),
            starts: Vec::new(),
        }
    }

    /// Opens an episode at its first state.
    fn begin(&mut self, s0: Vec<f32>) {
        self.episodes.push(Episode {
            states: vec![s0],
            actions: Vec::new(),
            rewards: Vec::new(),
        });
    }

    /// Appends a transition to the open episode.
    fn push(&mut self, a: Vec<f32>, r: f32, s_next: Vec<f32>) {
        let e = self.episodes.len() - 1;
        let ep = &mut self.episodes[e];
        ep.actions.push(a);
        ep.rewards.push(r);
        ep.states.push(s_next);
        if let Some(t) = ep.actions.len().checked_sub(HORIZON) {
            self.starts.push((e, t));
        }
    }

    /// The open episode's latest state.
    fn last_state(&self) -> &[f32] {
        self.episodes
            .last()
            .and_then(|e| e.states.last())
            .map_or(&[], Vec::as_slice)
    }

    /// `n` sub-trajectory starts, uniformly with replacement.
    fn sample(&self, n: usize, noise: &mut Noise) -> Vec<(usize, usize)> {
        (0..n)
            .map(|_| self.starts[noise.rng().random_range(0..self.starts.len())])
            .collect()
    }

    /// States `[H+1, B, d_s]`, actions `[H, B, A]` and rewards `[H, B]`, time-major.
    fn batch(&self, starts: &[(usize, usize)], dev: &Device) -> Result<(Tensor, Tensor, Tensor)> {
        let (b, h) = (starts.len(), HORIZON);
        let (mut s, mut a, mut r) = (Vec::new(), Vec::new(), Vec::new());
        for t in 0..=h {
            for &(e, t0) in starts {
                let ep = &self.episodes[e];
                s.extend_from_slice(&ep.states[t0 + t]);
                if t < h {
                    a.extend_from_slice(&ep.actions[t0 + t]);
                    r.push(ep.rewards[t0 + t]);
                }
            }
        }
        let da = a.len() / (h * b);
        Ok((
            Tensor::from_vec(s, (h + 1, b, self.state_dim), dev)?,
            Tensor::from_vec(a, (h, b, da), dev)?,
            Tensor::from_vec(r, (h, b), dev)?,
        ))
    }

    /// What a grounder reading `input` needs at `positions`: the states, and for a window
    /// grounder the W states ending at each position, zero-padded (mask 0) before the
    /// episode's start, never filled from another episode.
    fn obs(
        &self,
        positions: &[(usize, usize)],
        input: GrounderInput,
        dev: &Device,
    ) -> Result<ObsBatch> {
        let (n, ds) = (positions.len(), self.state_dim);
        let state: Vec<f32> = positions
            .iter()
            .flat_map(|&(e, t)| self.episodes[e].states[t].iter().copied())
            .collect();
        let mut obs = ObsBatch {
            state: Some(Tensor::from_vec(state, (n, ds), dev)?),
            ..ObsBatch::default()
        };
        match input {
            GrounderInput::State | GrounderInput::Nothing => {}
            GrounderInput::StateWindow { window } => {
                let (mut w, mut m) = (Vec::new(), Vec::new());
                for &(e, t) in positions {
                    let states = &self.episodes[e].states;
                    for k in 0..window {
                        match (t + k + 1).checked_sub(window) {
                            Some(i) => {
                                w.extend_from_slice(&states[i]);
                                m.push(1f32);
                            }
                            None => {
                                w.extend(std::iter::repeat_n(0f32, ds));
                                m.push(0f32);
                            }
                        }
                    }
                }
                obs.window = Some(Tensor::from_vec(w, (n, window, ds), dev)?);
                obs.window_mask = Some(Tensor::from_vec(m, (n, window), dev)?);
            }
            GrounderInput::Pixels => {
                bail!("this example observes states only; a pixel grounder has nothing to read")
            }
        }
        Ok(obs)
    }

    /// Per-dimension mean and std of every stored state, `[d_s]` each; a std below 0.01 (a
    /// coordinate that never moves) counts as 1.
    fn state_moments(&self, dev: &Device) -> Result<(Tensor, Tensor)> {
        let all: Vec<f32> = self
            .episodes
            .iter()
            .flat_map(|e| e.states.concat())
            .collect();
        let x = Tensor::from_vec(all, ((), self.state_dim), dev)?.to_dtype(DType::F64)?;
        let mean = x.mean(0)?;
        let std = x.broadcast_sub(&mean)?.sqr()?.mean(0)?.sqrt()?;
        let std = std.lt(0.01)?.where_cond(&std.ones_like()?, &std)?;
        Ok((mean.to_dtype(DType::F32)?, std.to_dtype(DType::F32)?))
    }

    /// The states of every episode (what MSAE pretraining cuts windows from).
    fn state_episodes(&self) -> Vec<Vec<Vec<f32>>> {
        self.episodes.iter().map(|e| e.states.clone()).collect()
    }
}

/// The first `n` rows of every field of `obs`.
fn first_rows(obs: &ObsBatch, n: usize) -> Result<ObsBatch> {
    let head = |t: &Option<Tensor>| t.as_ref().map(|t| t.narrow(0, 0, n)).transpose();
    Ok(ObsBatch {
        pixels: head(&obs.pixels)?,
        state: head(&obs.state)?,
        window: head(&obs.window)?,
        window_mask: head(&obs.window_mask)?,
        features: head(&obs.features)?,
    })
}

/// The return of one episode from `reset(seed)` under `policy`.
fn episode_return(
    env: &mut dyn Env,
    seed: u64,
    mut policy: impl FnMut(&[f32]) -> Result<Vec<f32>>,
) -> Result<f64> {
    let (obs, _) = env.reset(Some(seed))?;
    let mut s = state_of(&obs)?;
    let mut ret = 0.0;
    loop {
        let step = env.step(&policy(&s)?)?;
        ret += step.reward;
        if step.done() {
            return Ok(ret);
        }
        s = state_of(&step.obs)?;
    }
}

fn state_of(obs: &Observation) -> Result<Vec<f32>> {
    obs.state
        .clone()
        .ok_or_else(|| anyhow!("the observation has no state vector"))
}

fn to_f64(t: &Tensor) -> Result<f64> {
    Ok(t.to_dtype(DType::F64)?.to_scalar::<f64>()?)
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}
