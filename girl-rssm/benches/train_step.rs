//! One full world-model train step (forward, backward, global-norm clip, Adam) at the paper's
//! batch (50 sequences × 50 steps, action dim 4), for state observations (dim 39) and for 64×64
//! pixels; ms per step and the share of the CPU's peak FLOP/s (peak = the best of a measured
//! 2048³ GEMM in the same run). When a PyTorch venv exists, the same model in
//! `scripts/rssm_torch.py` runs in the same invocation and both are reported.
//!
//! `cargo bench -p girl-rssm` (both cases), `cargo bench -p girl-rssm -- state` (one case).
//! `GIRL_BENCH_STEPS` (default 5 state / 2 pixels) sets the measured steps; `GIRL_TORCH_PYTHON`
//! names the interpreter (default: `.venv-torch`, then `.venv-rssm` at the workspace root);
//! `GIRL_BENCH_ROUNDS` (default 3 state / 1 pixels) sets how many times candle and PyTorch
//! alternate; the reported ratio is the median of the per-round ratios.
//! `GIRL_BENCH_NO_TORCH=1` skips PyTorch.

use std::path::PathBuf;
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use girl_rssm::{
    flops, ModelTrainer, ObsConfig, Observations, Rssm, RssmConfig, SequenceBatch, TrainConfig,
};
use girl_traits::Noise;

const B: usize = 50;
const T: usize = 50;
const STATE_DIM: usize = 39;
const ACTION_DIM: usize = 4;

fn load() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

/// Best GFLOP/s of a 2048×2048×2048 f32 GEMM over a few repetitions.
fn gemm_peak() -> f64 {
    let dev = Device::Cpu;
    let mut noise = Noise::new(0);
    let n = 2048;
    let a = noise.randn((n, n), DType::F32, &dev).unwrap();
    let b = noise.randn((n, n), DType::F32, &dev).unwrap();
    let _ = a.matmul(&b).unwrap();
    (0..5)
        .map(|_| {
            let t0 = Instant::now();
            let c = a.matmul(&b).unwrap();
            let _ = c
                .get(0)
                .unwrap()
                .get(0)
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            2.0 * (n * n * n) as f64 / t0.elapsed().as_secs_f64() / 1e9
        })
        .fold(0.0, f64::max)
}

fn batch(cfg: &RssmConfig) -> SequenceBatch {
    let dev = Device::Cpu;
    let mut noise = Noise::new(1);
    let mut first = vec![0f32; B * T];
    for s in 0..B {
        first[s * T] = 1.0;
    }
    SequenceBatch {
        obs: Observations {
            state: cfg
                .obs
                .state_dim
                .map(|d| noise.randn((B, T, d), DType::F32, &dev).unwrap()),
            pixels: cfg.obs.pixels.map(|p| {
                noise
                    .rand((B, T, p.channels, p.size, p.size), DType::F32, &dev)
                    .unwrap()
            }),
        },
        actions: noise
            .rand((B, T, cfg.action_dim), DType::F32, &dev)
            .unwrap()
            .affine(2.0, -1.0)
            .unwrap(),
        rewards: noise.randn((B, T), DType::F32, &dev).unwrap(),
        is_first: Tensor::from_vec(first, (B, T), &dev).unwrap(),
        terminal: Tensor::zeros((B, T), DType::F32, &dev).unwrap(),
        grounding: noise.randn((B, T, cfg.d_g), DType::F32, &dev).unwrap(),
        tasks: None,
    }
}

fn torch_python() -> Option<PathBuf> {
    if std::env::var("GIRL_BENCH_NO_TORCH").is_ok() {
        return None;
    }
    if let Ok(p) = std::env::var("GIRL_TORCH_PYTHON") {
        return Some(PathBuf::from(p));
    }
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    [".venv-torch/bin/python", ".venv-rssm/bin/python"]
        .iter()
        .map(|p| root.join(p))
        .find(|p| p.exists())
}

fn torch_ms(python: &PathBuf, obs: &str, steps: usize) -> Option<(f64, String)> {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scripts/rssm_torch.py");
    let out = std::process::Command::new(python)
        .arg(script)
        .args([
            "--obs",
            obs,
            "--steps",
            &steps.to_string(),
            "--warmup",
            "1",
            "--threads",
            "2",
        ])
        .output()
        .ok()?;
    if !out.status.success() {
        eprintln!(
            "torch script failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        return None;
    }
    let line = String::from_utf8_lossy(&out.stdout)
        .lines()
        .last()?
        .to_string();
    let v: serde_json::Value = serde_json::from_str(&line).ok()?;
    Some((
        v["median_ms"].as_f64()?,
        v["torch"].as_str().unwrap_or("?").to_string(),
    ))
}

fn main() {
    if let Err(e) = girl_nn::runtime::configure() {
        eprintln!("{e}");
        std::process::exit(2);
    }
    let filter: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let peak = gemm_peak();
    println!(
        "girl-rssm train step, B={B} sequences × T={T} steps, action dim {ACTION_DIM}; load {}",
        load()
    );
    println!("peak (best 2048³ f32 GEMM, candle): {peak:.1} GFLOP/s");
    let python = torch_python();
    let cases = [
        ("state", ObsConfig::state(STATE_DIM), 5usize),
        ("pixels", ObsConfig::pixels(64), 2usize),
    ];
    for (name, obs, default_steps) in cases {
        if !filter.is_empty() && !filter.iter().any(|f| name.contains(f.as_str())) {
            continue;
        }
        let rounds: usize = std::env::var("GIRL_BENCH_ROUNDS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(if name == "state" { 3 } else { 1 })
            .max(1);
        let steps = std::env::var("GIRL_BENCH_STEPS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(default_steps);
        let cfg = RssmConfig::paper(obs, ACTION_DIM);
        let model = Rssm::new(cfg.clone(), &Device::Cpu, 0).unwrap();
        let data = batch(&cfg);
        let mut trainer = ModelTrainer::new(&model, TrainConfig::default()).unwrap();
        let mut noise = Noise::new(2);
        trainer.step(&model, &data, &(), 0, &mut noise).unwrap();
        let fl = flops::train_step_flops(&cfg, B, T);
        // candle and PyTorch alternate, round by round, so that both see the same machine (a
        // shared VM drifts by ±20 % over minutes); the verdict is the median per-round ratio
        let mut times = Vec::new();
        let mut ratios = Vec::new();
        let mut torch_all = Vec::new();
        let mut torch_version = None;
        for round in 0..rounds {
            let round_times: Vec<f64> = (0..steps)
                .map(|_| {
                    let t0 = Instant::now();
                    trainer.step(&model, &data, &(), 0, &mut noise).unwrap();
                    t0.elapsed().as_secs_f64() * 1e3
                })
                .collect();
            let cms = median(round_times.clone());
            times.extend(round_times);
            let torch = python.as_ref().and_then(|py| torch_ms(py, name, steps));
            match &torch {
                Some((tms, ver)) => {
                    ratios.push(cms / tms);
                    torch_all.push(*tms);
                    torch_version = Some(ver.clone());
                    println!(
                        "[{name}] round {}: candle {cms:.1} ms/step, torch {tms:.1} ms/step, candle/torch {:.2}; load {}",
                        round + 1,
                        cms / tms,
                        load()
                    );
                }
                None => println!(
                    "[{name}] round {}: candle {cms:.1} ms/step; load {}",
                    round + 1,
                    load()
                ),
            }
        }
        let ms = median(times.clone());
        // where one step's time goes: the loss's forward pass, backward, clipping + Adam
        let (mut fwd, mut bwd, mut opt) = (Vec::new(), Vec::new(), Vec::new());
        let vars = trainer.trainable().to_vec();
        let named = vars
            .iter()
            .enumerate()
            .map(|(i, v)| (i.to_string(), v.clone()))
            .collect();
        let mut adam = girl_nn::Adam::new(named, Default::default()).unwrap();
        for _ in 0..steps.min(2) {
            let t0 = Instant::now();
            let loss = model.loss(&data, &(), 0, &mut noise).unwrap();
            let t1 = Instant::now();
            let mut grads = loss.total.backward().unwrap();
            let t2 = Instant::now();
            girl_nn::clip_grad_norm(&mut grads, &vars, 100.0).unwrap();
            adam.step(&grads).unwrap();
            let t3 = Instant::now();
            fwd.push((t1 - t0).as_secs_f64() * 1e3);
            bwd.push((t2 - t1).as_secs_f64() * 1e3);
            opt.push((t3 - t2).as_secs_f64() * 1e3);
        }
        // the recurrent part alone: the posterior roll, forward and backward of Σh + Σz
        let (b, t) = (data.actions.dim(0).unwrap(), data.actions.dim(1).unwrap());
        let (mut rf, mut rb) = (f64::INFINITY, f64::INFINITY);
        for _ in 0..steps.min(2) {
            let t0 = Instant::now();
            let post = model
                .observe(&data.obs, &data.actions, &data.is_first, &mut noise)
                .unwrap();
            let total = (post.h.sum_all().unwrap() + post.z.sum_all().unwrap()).unwrap();
            let t1 = Instant::now();
            let _ = total.backward().unwrap();
            let t2 = Instant::now();
            rf = rf.min((t1 - t0).as_secs_f64() * 1e3);
            rb = rb.min((t2 - t1).as_secs_f64() * 1e3);
        }
        println!(
            "[{name}] candle: encoder + posterior roll alone ({b}×{t}): forward {rf:.1} ms, backward {rb:.1} ms"
        );
        println!(
            "[{name}] candle phases (ms, min of {}): forward {:.1}, backward {:.1}, clip + Adam {:.1}",
            fwd.len(),
            fwd.iter().cloned().fold(f64::INFINITY, f64::min),
            bwd.iter().cloned().fold(f64::INFINITY, f64::min),
            opt.iter().cloned().fold(f64::INFINITY, f64::min),
        );
        let gflops = fl / (ms / 1e3) / 1e9;
        println!(
            "[{name}] candle: {ms:.1} ms/step (median of {} steps over {rounds} rounds), {:.1} GFLOP counted, {gflops:.1} GFLOP/s = {:.1}% of peak; {} params; load {}",
            times.len(),
            fl / 1e9,
            100.0 * gflops / peak,
            model.num_params(),
            load()
        );
        match (&python, torch_version) {
            (Some(_), Some(ver)) => {
                let tms = median(torch_all);
                let ratio = median(ratios.clone());
                println!(
                    "[{name}] torch {ver}: {tms:.1} ms/step, {:.1} GFLOP/s = {:.1}% of peak; candle/torch = {ratio:.2} (median of per-round {:?}; {})",
                    fl / (tms / 1e3) / 1e9,
                    100.0 * fl / (tms / 1e3) / 1e9 / peak,
                    ratios.iter().map(|r| (r * 100.0).round() / 100.0).collect::<Vec<_>>(),
                    if ratio <= 1.0 { "target met" } else { "target NOT met" },
                );
            }
            (Some(_), None) => println!("[{name}] torch: the script did not run"),
            (None, _) => println!("[{name}] torch: no venv found (set GIRL_TORCH_PYTHON)"),
        }
    }
}
