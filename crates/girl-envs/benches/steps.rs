//! Env steps per second: native tasks (state and 64×64 pixels) and, with the `gymnasium`
//! feature, their MuJoCo counterparts through the bridge, in one run.
//!
//! `cargo bench -p girl-envs` (native only) or
//! `VIRTUAL_ENV=$PWD/.venv cargo bench -p girl-envs --features gymnasium` (both).
//! Set `GIRL_BENCH_SECONDS` (default 1.5) to change the time per measurement.

use std::time::{Duration, Instant};

use girl_envs::{make, EnvOptions, ObsMode, NATIVE_IDS};
use girl_traits::Env;
use rand::SeedableRng;

/// Steps/second over about `budget` of stepping with random actions (resets excluded).
fn measure(env: &mut dyn Env, budget: Duration) -> girl_traits::Result<(f64, f64)> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let actions: Vec<Vec<f32>> = (0..256)
        .map(|_| env.action_space().sample(&mut rng))
        .collect();
    let t_reset = Instant::now();
    env.reset(Some(0))?;
    let reset_ms = t_reset.elapsed().as_secs_f64() * 1e3;
    // Warm-up.
    for a in actions.iter().take(20) {
        if env.step(a)?.done() {
            env.reset(None)?;
        }
    }
    let mut steps = 0usize;
    let mut stepping = Duration::ZERO;
    while stepping < budget {
        let t = Instant::now();
        let mut done = false;
        for i in 0..64 {
            steps += 1;
            if env.step(&actions[(steps + i) % actions.len()])?.done() {
                done = true;
                break;
            }
        }
        stepping += t.elapsed();
        if done {
            env.reset(None)?;
        }
    }
    Ok((steps as f64 / stepping.as_secs_f64(), reset_ms))
}

fn load() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}

fn main() {
    // `cargo bench` passes `--bench`; ignore arguments.
    let budget = Duration::from_secs_f64(
        std::env::var("GIRL_BENCH_SECONDS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(1.5),
    );
    println!("load average before: {}", load());
    println!("| env | obs | steps/s | µs/step | reset ms |");
    println!("|---|---|---:|---:|---:|");
    let mut cheetah_native = None;
    for id in NATIVE_IDS {
        for (name, opts) in [
            ("state", EnvOptions::default()),
            (
                "pixels 64×64",
                EnvOptions {
                    obs: ObsMode::Pixels,
                    ..EnvOptions::default()
                },
            ),
        ] {
            let mut env = make(id, &opts).expect("native env");
            let (sps, reset_ms) = measure(env.as_mut(), budget).expect("native step");
            if id == "native/cheetah-run" && name == "state" {
                cheetah_native = Some(sps);
            }
            println!(
                "| {id} | {name} | {sps:.0} | {:.1} | {reset_ms:.2} |",
                1e6 / sps
            );
        }
    }
    #[cfg(feature = "gymnasium")]
    bridge(budget, cheetah_native);
    #[cfg(not(feature = "gymnasium"))]
    {
        let _ = cheetah_native;
        println!("(bridge counterparts skipped: build with --features gymnasium)");
    }
    println!("load average after: {}", load());
}

#[cfg(feature = "gymnasium")]
fn bridge(budget: Duration, cheetah_native: Option<f64>) {
    let pairs = [
        ("dmc/cheetah-run", "native/cheetah-run"),
        (
            "dmc/acrobot-swingup_sparse",
            "native/acrobot-swingup-sparse",
        ),
        ("dmc/finger-turn_hard", "native/finger-turn-hard"),
        ("mt10/push-v3", "native/push"),
        ("mt10/drawer-open-v3", "native/drawer"),
    ];
    let mut dmc_cheetah = None;
    for (id, native) in pairs {
        for (name, opts) in [
            ("state", EnvOptions::default()),
            (
                "pixels 64×64",
                EnvOptions {
                    obs: ObsMode::Pixels,
                    ..EnvOptions::default()
                },
            ),
        ] {
            if id.starts_with("mt10") && name != "state" {
                continue;
            }
            match make(id, &opts) {
                Ok(mut env) => match measure(env.as_mut(), budget) {
                    Ok((sps, reset_ms)) => {
                        if id == "dmc/cheetah-run" && name == "state" {
                            dmc_cheetah = Some(sps);
                        }
                        println!("| {id} (bridge; counterpart of {native}) | {name} | {sps:.0} | {:.1} | {reset_ms:.2} |", 1e6 / sps);
                    }
                    Err(e) => println!("| {id} | {name} | failed: {e} | | |"),
                },
                Err(e) => println!("| {id} | {name} | unavailable: {e} | | |"),
            }
        }
    }
    if let (Some(n), Some(d)) = (cheetah_native, dmc_cheetah) {
        println!("native cheetah-run (state) is {:.1}× faster per step than dm_control cheetah-run through the bridge", n / d);
    }
}
