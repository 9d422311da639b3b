//! Writes a PNG of every native task after a few random steps, for looking at the camera.
//!
//! `cargo run -p girl-envs --example snapshot -- OUT_DIR [SIZE]`

use std::io::BufWriter;

use girl_envs::{make_native, Distractor, EnvOptions, ObsMode, NATIVE_IDS};
use girl_traits::Env;
use rand::SeedableRng;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = std::path::PathBuf::from(args.next().unwrap_or_else(|| "snapshots".into()));
    let size: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(128);
    std::fs::create_dir_all(&out)?;
    for (k, id) in NATIVE_IDS.iter().enumerate() {
        for distract in [false, true] {
            let opts = EnvOptions {
                obs: ObsMode::StatePixels,
                width: size,
                height: size,
                distractor: if distract {
                    Distractor::Procedural { moving: true }
                } else {
                    Distractor::None
                },
                ..EnvOptions::default()
            };
            let mut env = make_native(id, &opts)?;
            env.reset(Some(k as u64))?;
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
            let mut ret = 0.0;
            for _ in 0..30 {
                let a = env.action_space().sample(&mut rng);
                ret += env.step(&a)?.reward;
            }
            let f = env.last_frame();
            let name = format!(
                "{}{}.png",
                id.replace('/', "_"),
                if distract { "_d" } else { "" }
            );
            let w = BufWriter::new(std::fs::File::create(out.join(&name))?);
            let mut enc = png::Encoder::new(w, f.width as u32, f.height as u32);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            enc.write_header()?.write_image_data(&f.rgb)?;
            println!(
                "{name}: return over 30 random steps {ret:.3}, state {:?}",
                env.task_state().map(|s| s
                    .iter()
                    .map(|v| (v * 100.0).round() / 100.0)
                    .collect::<Vec<_>>())
            );
        }
    }
    Ok(())
}
