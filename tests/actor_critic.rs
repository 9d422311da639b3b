//! The actor–critic learns a toy control problem in a differentiable "imagination", FiLM task
//! conditioning changes the policy per task, and its state round-trips exactly.

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};
use girl::actor_critic::{ActorCritic, ActorCriticConfig, ActorGrad, Trajectory};
use girl_traits::Noise;

const H: usize = 5;

/// Rolls `s ← s + a`, reward `−s²` (target `goal`), from `s0` under the actor.
fn rollout(
    ac: &ActorCritic,
    s0: &Tensor,
    goal: &Tensor,
    tasks: Option<&Tensor>,
    noise: &mut Noise,
) -> Trajectory {
    let mut s = s0.clone();
    let (mut feats, mut rewards, mut ents, mut draws) = (vec![s.clone()], vec![], vec![], vec![]);
    for _ in 0..H {
        let (a, ent, eps) = ac.act_sample(&s, tasks, noise).unwrap();
        draws.push(eps);
        s = (&s + a).unwrap();
        rewards.push(
            (&s - goal)
                .unwrap()
                .sqr()
                .unwrap()
                .neg()
                .unwrap()
                .squeeze(1)
                .unwrap(),
        );
        ents.push(ent);
        feats.push(s.clone());
    }
    let rewards = Tensor::stack(&rewards, 0).unwrap();
    Trajectory {
        feats: Tensor::stack(&feats, 0).unwrap(),
        continues: rewards.ones_like().unwrap(),
        rewards,
        entropies: Tensor::stack(&ents, 0).unwrap(),
        eps: Some(Tensor::stack(&draws, 0).unwrap()),
        tasks: tasks.cloned(),
    }
}

fn greedy_cost(ac: &ActorCritic, s0: &Tensor, goal: &Tensor, tasks: Option<&Tensor>) -> f32 {
    let (a, _) = ac.act(s0, tasks, &mut Noise::new(0), false).unwrap();
    (s0 + a)
        .unwrap()
        .sub(goal)
        .unwrap()
        .sqr()
        .unwrap()
        .mean_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

fn cfg(tasks: usize) -> ActorCriticConfig {
    ActorCriticConfig {
        hidden: 32,
        tasks,
        actor_lr: 3e-3,
        critic_lr: 3e-3,
        gamma: 0.9,
        ..ActorCriticConfig::paper()
    }
}

#[test]
fn actor_learns_to_reach_the_target_in_imagination() {
    let dev = Device::Cpu;
    let mut ac = ActorCritic::new(cfg(0), 1, 1, 7).unwrap();
    let mut noise = Noise::new(1);
    let test_s = Tensor::new(&[[-0.8f32], [-0.4], [0.0], [0.4], [0.8]], &dev).unwrap();
    let zero = Tensor::zeros((5, 1), DType::F32, &dev).unwrap();
    let before = greedy_cost(&ac, &test_s, &zero, None);
    for _ in 0..250 {
        let s0 = ((noise.rand((64, 1), DType::F32, &dev).unwrap() * 2.0).unwrap() - 1.0).unwrap();
        let goal = Tensor::zeros((64, 1), DType::F32, &dev).unwrap();
        let m = ac
            .update(&rollout(&ac, &s0, &goal, None, &mut noise))
            .unwrap();
        assert!(m["actor_loss"].is_finite() && m["critic_loss"].is_finite());
    }
    let after = greedy_cost(&ac, &test_s, &zero, None);
    // one greedy step from s must land near 0: the optimal action is −s (|s| < 1)
    assert!(
        after < 0.02 && after < before / 5.0,
        "cost before {before}, after {after}"
    );
    // the critic has learnt that states near the target are worth more
    let v = ac
        .value(&Tensor::new(&[[0.0f32], [0.9]], &dev).unwrap(), None)
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert!(v[0] > v[1], "values {v:?}");
}

#[test]
fn film_conditions_the_policy_on_the_task() {
    let dev = Device::Cpu;
    let mut ac = ActorCritic::new(cfg(2), 1, 1, 3).unwrap();
    let mut noise = Noise::new(2);
    // task 0 wants s → −0.5, task 1 wants s → +0.5, from the same states
    let onehot = |t: usize, n: usize| {
        let mut v = vec![0f32; 2 * n];
        for i in 0..n {
            v[i * 2 + t] = 1.0;
        }
        Tensor::from_vec(v, (n, 2), &dev).unwrap()
    };
    for step in 0..300 {
        let t = step % 2;
        let s0 = ((noise.rand((32, 1), DType::F32, &dev).unwrap() * 0.4).unwrap() - 0.2).unwrap();
        let goal = Tensor::full(if t == 0 { -0.5f32 } else { 0.5 }, (32, 1), &dev).unwrap();
        ac.update(&rollout(&ac, &s0, &goal, Some(&onehot(t, 32)), &mut noise))
            .unwrap();
    }
    let s = Tensor::zeros((1, 1), DType::F32, &dev).unwrap();
    let a0 = ac
        .act(&s, Some(&onehot(0, 1)), &mut noise, false)
        .unwrap()
        .0
        .to_vec2::<f32>()
        .unwrap()[0][0];
    let a1 = ac
        .act(&s, Some(&onehot(1, 1)), &mut noise, false)
        .unwrap()
        .0
        .to_vec2::<f32>()
        .unwrap()[0][0];
    assert!(a0 < -0.3 && a1 > 0.3, "task actions {a0}, {a1}");
}

#[test]
fn state_round_trips_and_resumes_identically() {
    let dev = Device::Cpu;
    let mut a = ActorCritic::new(cfg(0), 1, 1, 11).unwrap();
    let mut b = ActorCritic::new(cfg(0), 1, 1, 99).unwrap();
    let mut na = Noise::new(5);
    let s0 = Tensor::new(&[[0.3f32], [-0.6]], &dev).unwrap();
    let goal = Tensor::zeros((2, 1), DType::F32, &dev).unwrap();
    for _ in 0..3 {
        a.update(&rollout(&a, &s0, &goal, None, &mut na)).unwrap();
    }
    let state: HashMap<String, Tensor> = a.state().unwrap().into_iter().collect();
    b.load_state(&state).unwrap();
    b.set_return_norm(a.return_norm().clone());
    let mut nb = Noise::from_state(&na.state());
    for _ in 0..3 {
        a.update(&rollout(&a, &s0, &goal, None, &mut na)).unwrap();
        b.update(&rollout(&b, &s0, &goal, None, &mut nb)).unwrap();
    }
    for ((ka, ta), (kb, tb)) in a.state().unwrap().into_iter().zip(b.state().unwrap()) {
        assert_eq!(ka, kb);
        let (x, y) = (
            ta.flatten_all()
                .unwrap()
                .to_dtype(DType::F64)
                .unwrap()
                .to_vec1::<f64>()
                .unwrap(),
            tb.flatten_all()
                .unwrap()
                .to_dtype(DType::F64)
                .unwrap()
                .to_vec1::<f64>()
                .unwrap(),
        );
        assert_eq!(x, y, "{ka} differs after resume");
    }
    let mut missing = state.clone();
    missing.retain(|k, _| !k.contains("actor.l0.weight"));
    assert!(b.load_state(&missing).is_err());
    // seeded construction is reproducible
    let c = ActorCritic::new(cfg(0), 1, 1, 11).unwrap();
    let d = ActorCritic::new(cfg(0), 1, 1, 11).unwrap();
    assert_eq!(
        greedy_cost(&c, &s0, &goal, None).to_bits(),
        greedy_cost(&d, &s0, &goal, None).to_bits()
    );
}

#[test]
fn bad_inputs_are_errors() {
    assert!(ActorCritic::new(
        ActorCriticConfig {
            gamma: 1.5,
            ..cfg(0)
        },
        1,
        1,
        0
    )
    .is_err());
    assert!(ActorCritic::new(cfg(0), 0, 1, 0).is_err());
    let ac = ActorCritic::new(cfg(0), 3, 1, 0).unwrap();
    let wrong = Tensor::zeros((2, 4), DType::F32, &Device::Cpu).unwrap();
    assert!(ac.act(&wrong, None, &mut Noise::new(0), true).is_err());
}

/// Acting is inference: a sampled or greedy action leaves the spectral norm's power-iteration
/// vector where it was, and the same sample twice (same noise) is the same action. Training's
/// draws (`act_sample`) do step it.
#[test]
fn acting_leaves_the_actor_power_vector_alone() {
    let ac = ActorCritic::new(cfg(0), 3, 2, 5).unwrap();
    let s = Tensor::randn(0f32, 1.0, (4, 3), &Device::Cpu).unwrap();
    let u0 = ac.actor_power_vector().unwrap().to_vec1::<f32>().unwrap();
    let mut first = vec![];
    for sample in [true, false, true] {
        let (a, _) = ac.act(&s, None, &mut Noise::new(3), sample).unwrap();
        first.push(a.flatten_all().unwrap().to_vec1::<f32>().unwrap());
        assert_eq!(
            ac.actor_power_vector().unwrap().to_vec1::<f32>().unwrap(),
            u0
        );
    }
    assert_eq!(first[0], first[2], "the same draw gives the same action");
    assert_ne!(first[0], first[1], "a sample is not the mode");
    ac.act_sample(&s, None, &mut Noise::new(3)).unwrap();
    assert_ne!(
        ac.actor_power_vector().unwrap().to_vec1::<f32>().unwrap(),
        u0
    );
}

/// Mean imagined entropy per action dimension over the last `tail` of `updates` updates on the
/// toy problem, and the temperature after each update.
fn entropy_run(c: ActorCriticConfig, updates: usize, tail: usize) -> (f64, Vec<f64>) {
    let dev = Device::Cpu;
    let mut ac = ActorCritic::new(c, 1, 1, 7).unwrap();
    let mut noise = Noise::new(1);
    let (mut late, mut temps) = (0.0, vec![]);
    for i in 0..updates {
        let s0 = ((noise.rand((64, 1), DType::F32, &dev).unwrap() * 2.0).unwrap() - 1.0).unwrap();
        let goal = Tensor::zeros((64, 1), DType::F32, &dev).unwrap();
        let before = ac.temperature();
        let m = ac
            .update(&rollout(&ac, &s0, &goal, None, &mut noise))
            .unwrap();
        if let Some(target) = ac.config().entropy_target {
            // the dual step, to the last bit the f64 arithmetic gives
            let want = (before.ln() - ac.config().entropy_lr * (m["imag_entropy"] - target))
                .exp()
                .clamp(ac.config().entropy_min, ac.config().entropy_max);
            assert_eq!(ac.temperature(), want, "update {i}");
        } else {
            assert_eq!(ac.temperature(), before);
        }
        assert_eq!(m["entropy_temperature"], ac.temperature());
        if i >= updates - tail {
            late += m["imag_entropy"] / tail as f64;
        }
        temps.push(ac.temperature());
    }
    (late, temps)
}

#[test]
fn a_tuned_temperature_holds_the_actor_at_its_target_entropy() {
    let fixed = ActorCriticConfig {
        entropy: 1e-3,
        ..cfg(0)
    };
    let tuned = |target: f64| ActorCriticConfig {
        entropy_target: Some(target),
        entropy_lr: 0.05,
        ..fixed.clone()
    };
    // the toy's returns want a deterministic actor: with a small fixed bonus the entropy falls
    // towards the floor σ = min_std gives (about −0.88 nats)
    let (free, _) = entropy_run(fixed.clone(), 300, 50);
    // a target above that holds it there, a target below lets it fall as far as it goes
    let (held, temps) = entropy_run(tuned(0.0), 300, 50);
    let (low, low_temps) = entropy_run(tuned(-3.0), 300, 50);
    eprintln!(
        "late entropy: fixed {free:.3}, target 0 {held:.3} (temperature {:.4}), target −3 {low:.3}",
        temps.last().unwrap()
    );
    assert!(free < -0.5, "fixed bonus: late entropy {free}");
    assert!(held.abs() < 0.3, "target 0: late entropy {held}");
    assert!(
        temps.last().unwrap() > &1e-3,
        "target 0: temperature rose {temps:?}"
    );
    assert!(low < -0.5, "target −3: late entropy {low}");
    assert!(
        low_temps.windows(2).all(|w| w[1] <= w[0]),
        "target −3 is never reached, so the temperature only falls"
    );
}

#[test]
fn a_tuned_temperature_is_validated_and_resumes() {
    let tuned = ActorCriticConfig {
        entropy_target: Some(-0.5),
        ..cfg(0)
    };
    for bad in [
        ActorCriticConfig {
            entropy_target: Some(f64::NAN),
            ..tuned.clone()
        },
        ActorCriticConfig {
            entropy_lr: -1.0,
            ..tuned.clone()
        },
        ActorCriticConfig {
            entropy_min: 0.0,
            ..tuned.clone()
        },
        ActorCriticConfig {
            entropy: 2.0,
            ..tuned.clone()
        },
    ] {
        assert!(ActorCritic::new(bad, 1, 1, 0).is_err());
    }
    // without a target nothing is tuned, so nothing may be set
    let mut plain = ActorCritic::new(cfg(0), 1, 1, 0).unwrap();
    assert!(plain.set_temperature(0.1).is_err());
    assert_eq!(plain.temperature(), cfg(0).entropy);
    let mut ac = ActorCritic::new(tuned, 1, 1, 0).unwrap();
    assert!(ac.set_temperature(0.0).is_err() && ac.set_temperature(f64::INFINITY).is_err());
    ac.set_temperature(0.25).unwrap();
    assert_eq!(ac.temperature(), 0.25);
}

/// Actor–critic updates of the score-function test.
const UPDATES_REINFORCE: usize = 400;

/// The score-function estimator learns the toy problem without any gradient through its
/// dynamics, and refuses a trajectory without the actions' draws.
#[test]
fn the_reinforce_actor_learns_without_the_dynamics_gradient() {
    let dev = Device::Cpu;
    let c = ActorCriticConfig {
        actor_grad: ActorGrad::Reinforce,
        ..cfg(0)
    };
    let mut ac = ActorCritic::new(c, 1, 1, 7).unwrap();
    let mut noise = Noise::new(1);
    let test_s = Tensor::new(&[[-0.8f32], [-0.4], [0.0], [0.4], [0.8]], &dev).unwrap();
    let zero = Tensor::zeros((5, 1), DType::F32, &dev).unwrap();
    let before = greedy_cost(&ac, &test_s, &zero, None);
    for _ in 0..UPDATES_REINFORCE {
        let s0 = ((noise.rand((64, 1), DType::F32, &dev).unwrap() * 2.0).unwrap() - 1.0).unwrap();
        let goal = Tensor::zeros((64, 1), DType::F32, &dev).unwrap();
        // the rollout detached: only the score function can teach the actor
        let mut traj = rollout(&ac, &s0, &goal, None, &mut noise);
        traj.feats = traj.feats.detach();
        traj.rewards = traj.rewards.detach();
        ac.update(&traj).unwrap();
    }
    let after = greedy_cost(&ac, &test_s, &zero, None);
    eprintln!("reinforce: greedy cost {before:.4} → {after:.4}");
    assert!(after < before / 4.0, "cost before {before}, after {after}");
    let s0 = Tensor::new(&[[0.3f32], [-0.6]], &dev).unwrap();
    let goal = Tensor::zeros((2, 1), DType::F32, &dev).unwrap();
    let mut traj = rollout(&ac, &s0, &goal, None, &mut noise);
    traj.eps = None;
    assert!(ac.update(&traj).is_err());
}
