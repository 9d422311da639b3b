//! Adroit door, hammer and pen (gymnasium-robotics) from proprioception with ProprioGIRL: the
//! GIRL preset grounds state observations with the Masked State Autoencoder, pretrained on the
//! prefill's random-policy episodes (`grounder_pretrain_steps`, 5·10⁴ at paper scale) before
//! the first update and trained jointly afterwards; against the Dreamer-style baseline. The
//! same grid machinery as `examples/ablations.rs` (SCORES.json with the D4RL normalisation,
//! tables, DFM figure).
//!
//! ```sh
//! bash scripts/setup-python.sh
//! VIRTUAL_ENV=$PWD/.venv MUJOCO_GL=egl cargo run --release --features gymnasium --example adroit
//! ```

use std::path::PathBuf;

mod common;

use common::{GridArgs, GridDefaults, ObsFlag};
use girl::presets::Preset;

fn main() -> anyhow::Result<()> {
    girl_nn::runtime::configure()?;
    let grid =
        GridArgs::parse_with_about("Adroit door, hammer, pen with ProprioGIRL (MSAE grounding)");
    GridArgs::require_bridge("adroit", "Adroit", "");
    let defaults = GridDefaults {
        methods: vec![Preset::Girl, Preset::Dreamer],
        tasks: girl_envs::ADROIT_IDS
            .iter()
            .map(|t| t.to_string())
            .collect(),
        obs: ObsFlag::State,
        steps: 20_000,
        paper_steps: 3_000_000,
        out: PathBuf::from("runs/adroit"),
        eval_episodes: 5,
    };
    common::unless_stopped(grid.main(&defaults))?;
    Ok(())
}
