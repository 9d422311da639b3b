//! A whole world-model agent in one file, top to bottom: env, replay, world model, grounder,
//! trust region, actor–critic, and the collect/update loop. The trainer (`girl train`) adds
//! evaluation, checkpoints, resume and logging around exactly this.
//!
//! `cargo run --release --example dreamer_minimal -- [ENV] [STEPS]` (default native/reach, 3000)

use anyhow::Result;
use candle_core::Device;
use girl::actor_critic::{ActorCritic, ActorCriticConfig};
use girl::agent::{Agent, AgentParts, UpdateConfig};
use girl::replay::{Replay, ReplayConfig, StepLayout, StepRecord};
use girl_envs::EnvOptions;
use girl_grounding::{ConstantConfig, GrounderConfig};
use girl_rssm::{ObsConfig, Rssm, RssmConfig};
use girl_trust::{PerTask, TrustRegionConfig};
use rand::SeedableRng;

fn main() -> Result<()> {
    girl_nn::runtime::configure()?;
    let args: Vec<String> = std::env::args().skip(1).collect();
    let env_id = args.first().map_or("native/reach", String::as_str);
    let steps: u64 = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(3000);
    let (prefill, every, batch, seq) = (600u64, 4u64, 16usize, 32usize);

    // 1. The environment and what one replay row holds.
    let mut env = girl_envs::make(env_id, &EnvOptions::default())?;
    let state_dim = env
        .observation_space()
        .state
        .as_ref()
        .map_or(0, |s| s.dim());
    let action_dim = env.action_space().dim();
    let layout = StepLayout {
        state_dim,
        pixels: None,
        action_dim,
        feature_dim: 0,
    };
    let mut replay = Replay::new(
        layout,
        ReplayConfig {
            capacity: 100_000,
            ..ReplayConfig::default()
        },
    )?;

    // 2. The parts, one implementation per role. Swap any of them (see custom_agent.rs).
    let rssm = RssmConfig::small(ObsConfig::state(state_dim), action_dim);
    let grounder = GrounderConfig::Constant(ConstantConfig {
        d_g: rssm.d_g,
        ..ConstantConfig::paper()
    })
    .build(&Device::Cpu)?;
    let trust = PerTask::replicate(TrustRegionConfig::default().build()?, 1)?; // adaptive (δ, β)
    let actor_critic =
        ActorCritic::new(ActorCriticConfig::small(), rssm.feat_dim(), action_dim, 0)?;
    let world_model = Rssm::new(rssm, &Device::Cpu, 0)?;
    let parts = AgentParts {
        world_model,
        grounder,
        trust,
        actor_critic,
    };
    let mut agent = Agent::new(parts, layout, UpdateConfig::default(), 1, 0)?;

    // 3. Collect with the policy (random during prefill), update every `every` env steps.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let (mut t, mut episode) = (0u64, 0u64);
    while t < steps {
        let (mut obs, _) = env.reset(Some(episode))?;
        let zeros = vec![0.0; action_dim];
        replay.push(&StepRecord {
            state: obs.state.as_deref(),
            pixels: None,
            action: &zeros,
            reward: 0.0,
            is_first: true,
            is_terminal: false,
            task: 0,
            features: None,
        })?;
        let mut state = agent.act_state()?;
        let (mut first, mut ret) = (true, 0.0);
        loop {
            let action = if t < prefill {
                env.action_space().sample(&mut rng)
            } else {
                agent.act(&mut state, &obs, first, 0, true)?
            };
            first = false;
            let step = env.step(&action)?;
            t += 1;
            ret += step.reward;
            replay.push(&StepRecord {
                state: step.obs.state.as_deref(),
                pixels: None,
                action: &action,
                reward: step.reward as f32,
                is_first: false,
                is_terminal: step.terminated,
                task: 0,
                features: None,
            })?;
            if t >= prefill && t % every == 0 {
                let m = agent.update(&replay.sample(batch, seq, &mut rng)?, t)?;
                if t % 500 == 0 {
                    println!("step {t}: world model {:.3}, Δ {:.4}, β {:.3}, δ {:.3}, imagined return {:.2}", m["wm_total"], m["drift"], m["beta"], m["delta"], m["imag_return"]);
                }
            }
            if step.done() {
                break;
            }
            obs = step.obs;
        }
        episode += 1;
        println!("episode {episode}: return {ret:.2} ({t} steps)");
    }
    Ok(())
}
