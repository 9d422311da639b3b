//! Building an agent by hand: a grounder of your own and a trust region of your choice, composed
//! with GIRL's world model and actor–critic, trained on a native task for a few updates.
//!
//! `cargo run --release --example custom_agent`

use anyhow::Result;
use candle_core::{DType, Device, Tensor, Var};
use girl::actor_critic::{ActorCritic, ActorCriticConfig};
use girl::agent::{Agent, AgentParts, UpdateConfig};
use girl::replay::{Replay, ReplayConfig, StepLayout, StepRecord};
use girl_rssm::{ObsConfig, Rssm, RssmConfig};
use girl_traits::{Grounder, GrounderInput, ObsBatch};
use girl_trust::{FixedBeta, PerTask, Region};
use rand::SeedableRng;

/// A grounder of our own: a fixed random projection of the state vector, `c = tanh(W s)`.
/// It is frozen (no variables), so the world model cannot change what it says.
struct RandomProjection {
    w: Tensor,
}

impl Grounder for RandomProjection {
    fn dim(&self) -> usize {
        self.w.dims()[0]
    }
    fn input(&self) -> GrounderInput {
        GrounderInput::State
    }
    fn ground(&self, obs: &ObsBatch) -> girl_traits::Result<Tensor> {
        let s = obs.state.as_ref().ok_or_else(|| {
            girl_traits::Error::invalid("ObsBatch.state", "this grounder reads states")
        })?;
        Ok(s.matmul(&self.w.t()?)?.tanh()?)
    }
    fn vars(&self) -> Vec<Var> {
        Vec::new()
    }
}

fn main() -> Result<()> {
    girl_nn::runtime::configure()?;
    let dev = Device::Cpu;
    let mut env = girl_envs::make("native/reach", &girl_envs::EnvOptions::default())?;
    let state_dim = env
        .observation_space()
        .state
        .as_ref()
        .map(|s| s.dim())
        .unwrap_or(0);
    let action_dim = env.action_space().dim();

    // --- the parts -------------------------------------------------------------------------
    let rssm_cfg = RssmConfig::small(ObsConfig::state(state_dim), action_dim);
    let d_g = rssm_cfg.d_g;
    let grounder = RandomProjection {
        w: girl_traits::Noise::new(1).randn((d_g, state_dim), DType::F32, &dev)?,
    };
    girl_traits::testing::check_grounder(
        &grounder,
        &ObsBatch {
            state: Some(Tensor::zeros((3, state_dim), DType::F32, &dev)?),
            ..Default::default()
        },
    )?;
    let world_model = Rssm::new(rssm_cfg.clone(), &dev, 0)?;
    let trust = PerTask::replicate(Region::Fixed(FixedBeta::new(0.5)?), 1)?; // fixed β = 0.5
    let actor_critic = ActorCritic::new(
        ActorCriticConfig::small(),
        rssm_cfg.feat_dim(),
        action_dim,
        0,
    )?;
    let layout = StepLayout {
        state_dim,
        pixels: None,
        action_dim,
        feature_dim: 0,
    };
    let parts = AgentParts {
        world_model,
        grounder: Box::new(grounder),
        trust,
        actor_critic,
    };
    let mut agent = Agent::new(parts, layout, UpdateConfig::default(), 1, 0)?;

    // --- random data -----------------------------------------------------------------------
    let mut replay = Replay::new(
        layout,
        ReplayConfig {
            capacity: 10_000,
            ..ReplayConfig::default()
        },
    )?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    for ep in 0..4 {
        let (obs, _) = env.reset(Some(ep))?;
        replay.push(&StepRecord {
            state: obs.state.as_deref(),
            pixels: None,
            action: &vec![0.0; action_dim],
            reward: 0.0,
            is_first: true,
            is_terminal: false,
            task: 0,
            features: None,
        })?;
        loop {
            let a = env.action_space().sample(&mut rng);
            let s = env.step(&a)?;
            replay.push(&StepRecord {
                state: s.obs.state.as_deref(),
                pixels: None,
                action: &a,
                reward: s.reward as f32,
                is_first: false,
                is_terminal: s.terminated,
                task: 0,
                features: None,
            })?;
            if s.done() {
                break;
            }
        }
    }

    // --- a few updates, then act -------------------------------------------------------------
    for i in 0..10 {
        let batch = replay.sample(8, 16, &mut rng)?;
        let m = agent.update(&batch, replay.total())?;
        println!(
            "update {i}: world model {:.3}, drift {:.4}, β {:.2}, imagined return {:.3}",
            m["wm_total"], m["drift"], m["beta"], m["imag_return"]
        );
    }
    let (obs, _) = env.reset(Some(99))?;
    let mut state = agent.act_state()?;
    let a = agent.act(&mut state, &obs, true, 0, false)?;
    println!("greedy action at reset: {a:?}");
    Ok(())
}
