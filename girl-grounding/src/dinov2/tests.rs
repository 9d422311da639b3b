use super::*;

fn tiny() -> Dinov2Config {
    Dinov2Config {
        hidden_size: 16,
        num_hidden_layers: 2,
        num_attention_heads: 2,
        image_size: 28,
        ..Dinov2Config::base()
    }
}

#[test]
fn param_counts_match_the_checkpoints() {
    // facebook/dinov2-base has 86,580,480 parameters including the 768-entry mask token.
    assert_eq!(Dinov2Config::base().param_count() + 768, 86_580_480);
    assert_eq!(Dinov2Config::small().param_count() + 384, 22_056_576);
}

#[test]
fn random_backbone_runs_at_any_grid() {
    let b = Dinov2Backbone::random(tiny(), &mut Noise::new(0), &Device::Cpu).unwrap();
    for (h, w) in [(28, 28), (42, 28), (14, 56), (30, 29)] {
        let x = Tensor::zeros((2, 3, h, w), DType::F32, &Device::Cpu).unwrap();
        let y = b.forward(&x).unwrap();
        assert_eq!(y.dims(), [2, 1 + (h / 14) * (w / 14), 16]);
    }
    assert!(b
        .forward(&Tensor::zeros((1, 3, 10, 10), DType::F32, &Device::Cpu).unwrap())
        .is_err());
    assert!(b
        .forward(&Tensor::zeros((1, 2, 28, 28), DType::F32, &Device::Cpu).unwrap())
        .is_err());
}

#[test]
fn cpu_inference_path_matches_the_candle_path() {
    for swiglu in [false, true] {
        let cfg = Dinov2Config {
            use_swiglu_ffn: swiglu,
            layerscale_value: 0.7,
            ..tiny()
        };
        let b = Dinov2Backbone::random(cfg, &mut Noise::new(3), &Device::Cpu).unwrap();
        for (n, h, w) in [(3, 28, 28), (2, 30, 43), (1, 14, 14), (2, 126, 130)] {
            let x = Noise::new(4)
                .randn((n, 3, h, w), DType::F32, &Device::Cpu)
                .unwrap();
            let want: Vec<f32> = b
                .forward(&x)
                .unwrap()
                .narrow(1, 0, 1)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            let got: Vec<f32> = b.cls(&x).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            assert_eq!(got.len(), n * 16);
            let err = got
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            assert!(err < 1e-4, "swiglu {swiglu}, {n}×{h}×{w}: max error {err}");
        }
    }
}

#[test]
fn missing_tensor_names_file_and_tensor() {
    let b = Weights::from_tensors("/tmp/x.safetensors", HashMap::new());
    let err = Dinov2Backbone::from_weights(tiny(), &b)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("/tmp/x.safetensors")
            && err.contains("embeddings.patch_embeddings.projection.weight"),
        "{err}"
    );
}

#[test]
fn preprocess_rounds_to_patch_multiples() {
    let p = Preprocess::default();
    assert_eq!(p.target(64, 64, 14), (70, 70));
    assert_eq!(p.target(224, 224, 14), (224, 224));
    assert_eq!(p.target(3, 100, 14), (14, 98));
    let x = Tensor::ones((2, 1, 64, 64), DType::F32, &Device::Cpu).unwrap();
    assert_eq!(p.apply(&x, 14).unwrap().dims(), [2, 3, 70, 70]);
    assert!(Preprocess {
        size: Some(50),
        ..p.clone()
    }
    .validate(14)
    .is_err());
}
