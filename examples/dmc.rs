//! DeepMind Control from pixels (tab:tasks): the five diagnostic tasks and the three
//! distractor variants, GIRL grounded by DINOv2 (`--dinov2-weights`) or by the distilled
//! student (`--methods distill`), against the Dreamer-style baseline, through the gymnasium
//! bridge. The same grid machinery as `examples/ablations.rs` (SCORES.json, tables, DFM figure).
//!
//! ```sh
//! bash scripts/setup-python.sh
//! VIRTUAL_ENV=$PWD/.venv MUJOCO_GL=egl cargo run --release --features gymnasium --example dmc -- \
//!     --dinov2-weights DIR/model.safetensors
//! ```

use std::path::PathBuf;

mod common;

use common::{GridArgs, GridDefaults, ObsFlag};
use girl::presets::Preset;

fn main() -> anyhow::Result<()> {
    girl_nn::runtime::configure()?;
    let grid = GridArgs::parse_with_about(
        "DMC from pixels: five diagnostic tasks and three distractor variants",
    );
    GridArgs::require_bridge(
        "dmc",
        "DeepMind Control",
        " -- --dinov2-weights DIR/model.safetensors",
    );
    let uses_dinov2 = grid.methods.is_empty()
        || grid.methods.iter().any(|m| {
            matches!(
                m,
                Preset::Girl | Preset::FixedBeta | Preset::NoIntrinsic | Preset::Distill
            )
        });
    if uses_dinov2 && grid.dinov2_weights.is_none() {
        eprintln!(
            "GIRL grounds DMC pixels with DINOv2: pass --dinov2-weights DIR/model.safetensors \
             (Hugging Face facebook/dinov2-base layout, config.json beside it), or choose \
             methods that need no backbone, e.g. --methods no-ground,vae,dreamer"
        );
        std::process::exit(2);
    }
    let defaults = GridDefaults {
        methods: vec![Preset::Girl, Preset::Dreamer],
        tasks: girl_envs::DMC_IDS
            .iter()
            .chain(&girl_envs::DMC_DISTRACTOR_IDS)
            .map(|t| t.to_string())
            .collect(),
        obs: ObsFlag::Pixels,
        steps: 20_000,
        paper_steps: 3_000_000,
        out: PathBuf::from("runs/dmc"),
        eval_episodes: 5,
    };
    common::unless_stopped(grid.main(&defaults))?;
    Ok(())
}
