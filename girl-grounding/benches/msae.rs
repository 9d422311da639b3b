//! `cargo bench -p girl-grounding --bench msae`: one MSAE grounding step at the paper's size
//! (B·T = 2 500 windows of 16 states, 4 layers, d_model 64): the masked encoder pass that gives
//! c_t and the loss, then its backward pass, in ms, median of `GIRL_BENCH_REPS` (5).
//!
//! Environment: `GIRL_BENCH_WINDOWS` (2500; 512 at the small size), `GIRL_BENCH_STATE_DIM` (17,
//! cheetah-run's), `GIRL_BENCH_SIZE` (`paper`, or `small`: `MsaeConfig::small`, 2 layers,
//! d_model 32, at the small preset's B·T = 16 × 32).

use std::time::Instant;

use candle_core::{DType, Device};
use girl_grounding::{MsaeConfig, MsaeGrounder};
use girl_traits::Noise;

fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> anyhow::Result<()> {
    let cpu = girl_nn::runtime::configure()?;
    let small = std::env::var("GIRL_BENCH_SIZE").is_ok_and(|s| s == "small");
    let n = env_usize("GIRL_BENCH_WINDOWS", if small { 512 } else { 2500 });
    let reps = env_usize("GIRL_BENCH_REPS", 5).max(1);
    let state_dim = env_usize("GIRL_BENCH_STATE_DIM", 17);
    let cfg = if small {
        MsaeConfig::small(state_dim)
    } else {
        MsaeConfig::paper(state_dim)
    };
    let dev = Device::Cpu;
    let msae = MsaeGrounder::new(cfg.clone(), &dev)?;
    let mut noise = Noise::new(0);
    let window = noise.randn((n, cfg.window, cfg.state_dim), DType::F32, &dev)?;
    let (mut fwd, mut bwd) = (vec![], vec![]);
    for rep in 0..=reps {
        let t = Instant::now();
        let (c, l) = msae.embed_and_loss(&window, None, &mut noise)?;
        let total = (c.sqr()?.mean_all()? + l.loss)?;
        let _ = total.to_scalar::<f32>()?;
        let t_fwd = t.elapsed().as_secs_f64();
        let grads = total.backward()?;
        let t_all = t.elapsed().as_secs_f64();
        drop(grads);
        if rep > 0 {
            fwd.push(1e3 * t_fwd);
            bwd.push(1e3 * (t_all - t_fwd));
        }
    }
    let (f, b) = (median(fwd), median(bwd));
    println!("{cpu:?}");
    println!(
        "MSAE step, {n} windows × {} states, {} layers, d_model {}: forward {f:.0} ms, backward {b:.0} ms, total {:.0} ms",
        cfg.window,
        cfg.layers,
        cfg.d_model,
        f + b
    );
    Ok(())
}
