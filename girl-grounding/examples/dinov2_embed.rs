//! Prints the DINOv2 CLS embedding Φ(o) (before the projection) of one image as a JSON array.
//!
//! ```text
//! cargo run --release -p girl-grounding --example dinov2_embed -- \
//!     --weights DIR/model.safetensors --config DIR/config.json --image FILE.png
//! ```
//!
//! The image is read as 8-bit RGB (grey is repeated), scaled to `[0, 1]`, resized so that each
//! side is the nearest multiple of the patch size (antialiased bicubic; nothing happens when it
//! already is one) and normalised with the ImageNet mean and std — as `Dinov2Grounder` does.

use anyhow::{bail, Context, Result};
use candle_core::Device;
use girl_grounding::{io, Dinov2Backbone, Dinov2Config, Preprocess};

fn main() -> Result<()> {
    girl_nn::runtime::configure()?;
    let mut weights = None;
    let mut config = None;
    let mut image = None;
    let mut args = std::env::args().skip(1);
    while let Some(flag) = args.next() {
        let value = args
            .next()
            .with_context(|| format!("{flag} needs a value"))?;
        match flag.as_str() {
            // The `model.safetensors` of a facebook/dinov2-* checkpoint (Hugging Face layout).
            "--weights" => weights = Some(value),
            // Its `config.json`.
            "--config" => config = Some(value),
            // The input image (PNG).
            "--image" => image = Some(value),
            other => {
                bail!("unknown flag {other}; usage: --weights FILE --config FILE --image FILE.png")
            }
        }
    }
    let (Some(weights), Some(config), Some(image)) = (weights, config, image) else {
        bail!("usage: dinov2_embed --weights DIR/model.safetensors --config DIR/config.json --image FILE.png");
    };
    let device = Device::Cpu;
    let cfg = Dinov2Config::from_file(&config)?;
    let patch = cfg.patch_size;
    let backbone = Dinov2Backbone::load(cfg, &weights, &device)?;
    let img = io::read_png(&image)?;
    let pixels = io::images_to_tensor(&[img], &device)?;
    let x = Preprocess::default().apply(&pixels, patch)?;
    let cls = backbone.cls(&x)?.squeeze(0)?.to_vec1::<f32>()?;
    println!("{}", serde_json::to_string(&cls)?);
    Ok(())
}
