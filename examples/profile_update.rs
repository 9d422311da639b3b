//! Times the parts of one agent update (world model, imagination, actor–critic) and one acting
//! step on a native task. `cargo run --release --example profile_update -- [ENV] [PRESET] [SIZE]
//! [BATCH] [SEQ]` (defaults: native/reach, girl, small and the size's batch); prints a Markdown
//! table.

use anyhow::Result;
use clap::ValueEnum;
use girl::presets::{Preset, Size};
use girl::trainer::{RunConfig, Trainer};
use girl_envs::EnvOptions;

fn main() -> Result<()> {
    girl_traits::alloc::retain_freed_memory();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let env = args
        .first()
        .map_or("native/reach", String::as_str)
        .to_string();
    let preset = args
        .get(1)
        .map(|p| Preset::from_str(p, true))
        .transpose()
        .map_err(anyhow::Error::msg)?
        .unwrap_or(Preset::Girl);
    let size = args
        .get(2)
        .map(|p| Size::from_str(p, true))
        .transpose()
        .map_err(anyhow::Error::msg)?
        .unwrap_or(Size::Small);
    let dir = std::env::temp_dir().join(format!("girl-profile-{}", std::process::id()));
    let mut cfg = RunConfig::new(&env, EnvOptions::default(), preset, size, 0, None)?;
    if let Some(b) = args.get(3) {
        cfg.batch = b.parse()?;
    }
    if let Some(t) = args.get(4) {
        cfg.seq = t.parse()?;
    }
    cfg.prefill = 400;
    cfg.steps = 400 + 4 * 30;
    cfg.eval_every = 0;
    cfg.log_every = 1;
    cfg.checkpoint_every = u64::MAX / 2;
    let mut t = Trainer::open(&dir, cfg)?.quiet();
    let start = std::time::Instant::now();
    t.run()?;
    let total = start.elapsed().as_secs_f64();
    let text = std::fs::read_to_string(t.metrics_path())?;
    let mut rows: Vec<(f64, f64, f64)> = Vec::new();
    for line in text.lines() {
        let v: serde_json::Value = serde_json::from_str(line)?;
        if v["kind"] == "train" {
            let m = &v["metrics"];
            rows.push((
                m["time_wm_ms"].as_f64().unwrap_or(0.0),
                m["time_imagine_ms"].as_f64().unwrap_or(0.0),
                m["time_actor_critic_ms"].as_f64().unwrap_or(0.0),
            ));
        }
    }
    let n = rows.len().max(1) as f64;
    let mean = |f: fn(&(f64, f64, f64)) -> f64| rows.iter().map(f).sum::<f64>() / n;
    println!(
        "| {env} {} {size:?} | ms per update |\n|---|---|",
        preset.name()
    );
    println!(
        "| world model (grounder, loss, backward, Adam, trust region) | {:.1} |",
        mean(|r| r.0)
    );
    println!(
        "| imagination (H steps, rewards, EIG bonus) | {:.1} |",
        mean(|r| r.1)
    );
    println!(
        "| actor–critic (two backward passes, Adam) | {:.1} |",
        mean(|r| r.2)
    );
    println!("| updates timed | {} |", rows.len());
    println!("| whole run incl. prefill and acting, s | {total:.1} |");
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
