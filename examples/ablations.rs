//! The ablation grid of sec:ablations as one command: methods × tasks × seeds of `girl train`
//! runs, every run's final normalised score in girl-eval's `SCORES.json`, the
//! tab:dmc_main / tab:ablations-style tables (IQM, PI, DFM(L) with stratified-bootstrap
//! intervals) and the DFM-vs-horizon figure of sec:dfm_horizon.
//!
//! ```sh
//! cargo run --release --example ablations                      # native tasks, state, CPU scale
//! cargo run --release --example ablations -- --shard 0/2 &     # spread over two processes,
//! cargo run --release --example ablations -- --shard 1/2 &     # then:
//! cargo run --release --example ablations -- --report-only
//! cargo run --release --example ablations -- --obs pixels --methods girl,no-ground,vae,distill \
//!     --dinov2-weights DIR/model.safetensors
//! ```
//! Rerunning the same command resumes: finished runs are read back, unfinished ones continue
//! from their last checkpoint. Flags: `--help`; the layout of the directory: `docs/suites.md`.

use std::path::PathBuf;

mod common;

use common::{GridArgs, GridDefaults, ObsFlag};
use girl::presets::Preset;

fn main() -> anyhow::Result<()> {
    girl_nn::runtime::configure()?;
    let grid = GridArgs::parse_with_about(
        "The ablation grid: presets × tasks × seeds → SCORES.json, tables, DFM figure",
    );
    let pixels = grid.obs.is_some_and(|o| o != ObsFlag::State);
    // the pixel-only methods join when the grid observes pixels
    let mut methods = vec![
        Preset::Girl,
        Preset::NoGround,
        Preset::FixedBeta,
        Preset::NoIntrinsic,
        Preset::Dreamer,
    ];
    if pixels {
        methods.push(Preset::Vae);
        if grid.dinov2_weights.is_some() {
            methods.push(Preset::Distill);
        }
    }
    let defaults = GridDefaults {
        methods,
        tasks: vec![
            "native/reach".into(),
            "native/acrobot-swingup-sparse".into(),
        ],
        obs: ObsFlag::State,
        steps: 4_000,
        paper_steps: 3_000_000,
        out: PathBuf::from("runs/ablations"),
        eval_episodes: 5,
    };
    common::unless_stopped(grid.main(&defaults))?;
    Ok(())
}
