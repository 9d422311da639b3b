//! Golden test: the candle DINOv2 against `transformers.Dinov2Model` on tiny random models
//! (fixtures written by `scripts/dinov2_fixture.py`).

use std::path::{Path, PathBuf};

use candle_core::Device;
use girl_grounding::{io, Dinov2Backbone, Dinov2Config, Preprocess};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

#[test]
fn dinov2_cls_matches_transformers() {
    let dir = fixtures();
    let reference = dir.join("dinov2_reference.json");
    if !reference.is_file() {
        eprintln!(
            "SKIPPED: {} is absent; run scripts/dinov2_fixture.py to create the fixtures",
            reference.display()
        );
        return;
    }
    let refs: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&reference).unwrap()).unwrap();
    let models = refs["models"].as_object().unwrap();
    assert!(models.len() >= 2);
    let mut checked = 0;
    for (model, images) in models {
        let cfg = Dinov2Config::from_file(dir.join(model).join("config.json")).unwrap();
        let patch = cfg.patch_size;
        let backbone =
            Dinov2Backbone::load(cfg, dir.join(model).join("model.safetensors"), &Device::Cpu)
                .unwrap();
        for (image, want) in images.as_object().unwrap() {
            let want: Vec<f64> = want
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            let img = io::read_png(dir.join(image)).unwrap();
            let x = Preprocess::default()
                .apply(&io::images_to_tensor(&[img], &Device::Cpu).unwrap(), patch)
                .unwrap();
            let got = backbone
                .cls(&x)
                .unwrap()
                .squeeze(0)
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            assert_eq!(got.len(), want.len());
            let scale = want.iter().map(|v| v.abs()).fold(0.0, f64::max);
            let worst = got
                .iter()
                .zip(&want)
                .map(|(g, w)| (f64::from(*g) - w).abs())
                .fold(0.0, f64::max);
            assert!(
                worst <= 1e-4 * scale,
                "{model}/{image}: max |Δ| = {worst:e}, 1e-4 × scale = {:e}",
                1e-4 * scale
            );
            checked += 1;
        }
    }
    assert!(checked >= 6);
}

#[test]
fn mismatched_weights_name_the_file_and_tensor() {
    let dir = fixtures().join("dinov2_tiny");
    let weights = dir.join("model.safetensors");
    if !weights.is_file() {
        eprintln!("SKIPPED: {} is absent", weights.display());
        return;
    }
    let wrong = Dinov2Config {
        hidden_size: 48,
        ..Dinov2Config::from_file(dir.join("config.json")).unwrap()
    };
    let err = Dinov2Backbone::load(wrong, &weights, &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("model.safetensors")
            && err.contains("embeddings.patch_embeddings.projection.weight")
            && err.contains("shape"),
        "{err}"
    );
    let deeper = Dinov2Config {
        num_hidden_layers: 3,
        ..Dinov2Config::from_file(dir.join("config.json")).unwrap()
    };
    let err = Dinov2Backbone::load(deeper, &weights, &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("encoder.layer.2.") && err.contains("missing"),
        "{err}"
    );
    let err = Dinov2Backbone::load(
        Dinov2Config::base(),
        dir.join("nope.safetensors"),
        &Device::Cpu,
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("nope.safetensors") && err.contains("not found"),
        "{err}"
    );
}
