//! Synthetic sequence data for the integration tests.
#![allow(dead_code)]

use candle_core::{DType, Device, Tensor};
use girl_rssm::{Observations, RssmConfig, SequenceBatch};
use girl_traits::Noise;

/// A batch from a small linear system driven by random actions: `x' = 0.9·x + 0.3·B·a`,
/// reward `x[0]`, grounding `tanh(W x)`, episode starts at t = 0 (and at `restart` if given).
pub fn synthetic(
    cfg: &RssmConfig,
    b: usize,
    t: usize,
    seed: u64,
    restart: Option<usize>,
) -> SequenceBatch {
    let dev = Device::Cpu;
    let mut noise = Noise::new(seed);
    let ds = cfg.obs.state_dim.unwrap_or(3);
    let a_dim = cfg.action_dim;
    let acts: Vec<f32> = noise
        .rand((b, t, a_dim), DType::F32, &dev)
        .unwrap()
        .affine(2.0, -1.0)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let mut fixed = Noise::new(99);
    let bmat: Vec<f32> = fixed
        .randn((a_dim, ds), DType::F32, &dev)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let wmat: Vec<f32> = fixed
        .randn((ds, cfg.d_g), DType::F32, &dev)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let mut states = vec![0f32; b * t * ds];
    let mut actions = vec![0f32; b * t * a_dim];
    let mut rewards = vec![0f32; b * t];
    let mut first = vec![0f32; b * t];
    let mut grounding = vec![0f32; b * t * cfg.d_g];
    for s in 0..b {
        let mut x = vec![0.5f32; ds];
        for i in 0..t {
            let start = i == 0 || Some(i) == restart;
            if start {
                first[s * t + i] = 1.0;
                x = (0..ds).map(|j| 0.5 - 0.25 * j as f32).collect();
            } else {
                let a = &acts[(s * t + i) * a_dim..(s * t + i + 1) * a_dim];
                actions[(s * t + i) * a_dim..(s * t + i + 1) * a_dim].copy_from_slice(a);
                for j in 0..ds {
                    let push: f32 = (0..a_dim).map(|k| a[k] * bmat[k * ds + j]).sum();
                    x[j] = 0.9 * x[j] + 0.3 * push;
                }
            }
            states[(s * t + i) * ds..(s * t + i + 1) * ds].copy_from_slice(&x);
            rewards[s * t + i] = x[0];
            for g in 0..cfg.d_g {
                let v: f32 = (0..ds).map(|j| x[j] * wmat[j * cfg.d_g + g]).sum();
                grounding[(s * t + i) * cfg.d_g + g] = v.tanh();
            }
        }
    }
    let state = Tensor::from_vec(states, (b, t, ds), &dev).unwrap();
    let pixels = cfg.obs.pixels.map(|p| {
        // a frame whose brightness encodes the first state coordinate
        let flat = state
            .narrow(2, 0, 1)
            .unwrap()
            .affine(0.5, 0.5)
            .unwrap()
            .clamp(0f32, 1f32)
            .unwrap();
        flat.reshape((b, t, 1, 1, 1))
            .unwrap()
            .broadcast_as((b, t, p.channels, p.size, p.size))
            .unwrap()
            .contiguous()
            .unwrap()
    });
    SequenceBatch {
        obs: Observations {
            state: cfg.obs.state_dim.map(|_| state.clone()),
            pixels,
        },
        actions: Tensor::from_vec(actions, (b, t, a_dim), &dev).unwrap(),
        rewards: Tensor::from_vec(rewards, (b, t), &dev).unwrap(),
        is_first: Tensor::from_vec(first, (b, t), &dev).unwrap(),
        terminal: Tensor::zeros((b, t), DType::F32, &dev).unwrap(),
        grounding: Tensor::from_vec(grounding, (b, t, cfg.d_g), &dev).unwrap(),
        tasks: (cfg.tasks > 0).then(|| (0..b).map(|i| i % cfg.tasks).collect()),
    }
}

/// A tiny config for fast tests.
pub fn tiny(obs: girl_rssm::ObsConfig) -> RssmConfig {
    RssmConfig {
        deter: 16,
        stoch: 4,
        hidden: 16,
        embed: 16,
        cnn_depth: 2,
        d_g: 6,
        ensemble: 3,
        projector_hidden: 8,
        ..RssmConfig::small(obs, 2)
    }
}

pub fn flat(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}
