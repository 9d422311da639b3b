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

use clap::Parser;
use girl::grid::{GridArgs, GridDefaults, ObsFlag};
use girl::presets::Preset;

#[derive(Parser)]
#[command(about = "Adroit door, hammer, pen with ProprioGIRL (MSAE grounding)")]
struct Args {
    #[command(flatten)]
    grid: GridArgs,
}

fn main() -> anyhow::Result<()> {
    girl_traits::runtime::configure();
    let a = Args::parse();
    if !cfg!(feature = "gymnasium") {
        eprintln!(
            "Adroit runs through the gymnasium bridge. Set it up and build with it:\n\n    \
             bash scripts/setup-python.sh\n    \
             VIRTUAL_ENV=$PWD/.venv MUJOCO_GL=egl cargo run --release --features gymnasium --example adroit"
        );
        std::process::exit(2);
    }
    let defaults = GridDefaults {
        methods: vec![Preset::Girl, Preset::Dreamer],
        tasks: girl_envs::ADROIT_IDS
            .iter()
            .map(|t| t.to_string())
            .collect(),
        obs: ObsFlag::State,
        steps: 20_000,
        out: PathBuf::from("runs/adroit"),
    };
    a.grid.main(&defaults)?;
    Ok(())
}
