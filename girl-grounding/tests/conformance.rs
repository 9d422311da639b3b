//! Every grounder passes `girl_traits::testing::check_grounder`; frozen parts stay frozen.

use std::path::Path;
use std::sync::Arc;

use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use girl_grounding::*;
use girl_traits::testing::check_grounder;
use girl_traits::{FeatureCache, Grounder, GrounderInput, GrounderTraining, Noise, ObsBatch};

fn tiny_backbone() -> Arc<Dinov2Backbone> {
    let cfg = Dinov2Config {
        hidden_size: 32,
        num_hidden_layers: 2,
        num_attention_heads: 4,
        image_size: 56,
        ..Dinov2Config::base()
    };
    Arc::new(Dinov2Backbone::random(cfg, &mut Noise::new(0), &Device::Cpu).unwrap())
}

fn frames(n: usize, s: usize) -> ObsBatch {
    let pixels = Noise::new(5)
        .rand((n, 3, s, s), DType::F32, &Device::Cpu)
        .unwrap();
    ObsBatch {
        pixels: Some(pixels),
        ..ObsBatch::default()
    }
}

fn teacher(d_g: usize) -> Dinov2Grounder {
    let pre = Preprocess {
        size: Some(28),
        ..Preprocess::default()
    };
    Dinov2Grounder::new(tiny_backbone(), d_g, pre, 2, &mut Noise::new(1)).unwrap()
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

#[test]
fn dinov2_conforms() {
    let g = teacher(16);
    assert!(g.cache().is_some() && g.input() == GrounderInput::Pixels);
    check_grounder(&g, &frames(3, 32)).unwrap();
    assert_eq!(
        g.vars().len(),
        4,
        "only W_proj, b_proj and the LN's affine parameters train"
    );
    assert!(g
        .ground(&ObsBatch {
            state: Some(Tensor::zeros((2, 3), DType::F32, &Device::Cpu).unwrap()),
            ..ObsBatch::default()
        })
        .is_err());
}

#[test]
fn dinov2_from_fixture_files_conforms() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/dinov2_tiny");
    if !dir.join("model.safetensors").is_file() {
        eprintln!("SKIPPED: fixtures absent (run scripts/dinov2_fixture.py)");
        return;
    }
    let cfg = GrounderConfig::Dinov2(Dinov2GrounderConfig {
        weights: dir.join("model.safetensors"),
        d_g: 8,
        ..Dinov2GrounderConfig::paper()
    });
    let g = cfg.build(&Device::Cpu).unwrap();
    check_grounder(g.as_ref(), &frames(2, 64)).unwrap();
    let missing = GrounderConfig::Dinov2(Dinov2GrounderConfig {
        weights: dir.join("absent.safetensors"),
        ..Dinov2GrounderConfig::paper()
    });
    let err = match missing.build(&Device::Cpu) {
        Ok(_) => panic!("a missing weights file was accepted"),
        Err(e) => e.to_string(),
    };
    assert!(err.contains("absent.safetensors"), "{err}");
}

#[test]
fn frozen_backbone_unchanged_after_an_optimiser_step() {
    let g = teacher(8);
    let obs = frames(2, 28);
    let px = obs.pixels.as_ref().unwrap();
    let feats_before = values(&g.features(px).unwrap());
    let w_before = values(&g.projection().linear.w);
    let mut opt = AdamW::new(
        g.vars(),
        ParamsAdamW {
            lr: 1e-2,
            weight_decay: 0.0,
            ..ParamsAdamW::default()
        },
    )
    .unwrap();
    let c = g.ground(&obs).unwrap();
    let target = Tensor::ones(c.dims(), DType::F32, &Device::Cpu).unwrap();
    let loss = (c - target).unwrap().sqr().unwrap().sum_all().unwrap();
    let grads = loss.backward().unwrap();
    for v in g.vars() {
        assert!(
            grads.get(v.as_tensor()).is_some(),
            "a projection variable got no gradient"
        );
    }
    opt.step(&grads).unwrap();
    assert_eq!(
        values(&g.features(px).unwrap()),
        feats_before,
        "the backbone moved"
    );
    assert_ne!(
        values(&g.projection().linear.w),
        w_before,
        "W_proj did not train"
    );
}

#[test]
fn msae_conforms_with_padded_windows() {
    let g = MsaeConfig::small(5).build(&Device::Cpu).unwrap();
    assert_eq!(g.input(), GrounderInput::StateWindow { window: 16 });
    let window = Noise::new(2)
        .randn((4, 16, 5), DType::F32, &Device::Cpu)
        .unwrap();
    let mask: Vec<f32> = (0..64)
        .map(|i| if i / 16 == 1 && i % 16 < 10 { 0.0 } else { 1.0 })
        .collect();
    let obs = ObsBatch {
        window: Some(window),
        window_mask: Some(Tensor::from_vec(mask, (4, 16), &Device::Cpu).unwrap()),
        ..ObsBatch::default()
    };
    check_grounder(&g, &obs).unwrap();
    let wrong = ObsBatch {
        window: Some(Tensor::zeros((2, 8, 5), DType::F32, &Device::Cpu).unwrap()),
        ..ObsBatch::default()
    };
    assert!(g.ground(&wrong).is_err());
    let paper = MsaeConfig::paper(24).build(&Device::Cpu).unwrap();
    let n: usize = paper.vars().iter().map(|v| v.elem_count()).sum();
    assert!(
        (200_000..400_000).contains(&n),
        "{n} parameters, the paper says ≈ 0.3 M"
    );
}

#[test]
fn vae_conforms_and_trains_end_to_end() {
    let cfg = VaeConfig {
        width: 4,
        image_size: 32,
        latent: 32,
        d_g: 8,
        ..VaeConfig::small()
    };
    let g = cfg.build(&Device::Cpu).unwrap();
    check_grounder(&g, &frames(3, 32)).unwrap();
    assert!(g.cache().is_none());
    assert!(
        g.ground(&frames(2, 28)).is_err(),
        "wrong frame size accepted"
    );
    // Flat-coloured frames: learnable (uniform noise would sit at its irreducible error).
    let colours = Noise::new(9)
        .rand((8, 3, 1, 1), DType::F32, &Device::Cpu)
        .unwrap();
    let px = &colours
        .broadcast_as((8, 3, 32, 32))
        .unwrap()
        .contiguous()
        .unwrap();
    let mut opt = AdamW::new(
        g.vars(),
        ParamsAdamW {
            lr: 3e-3,
            weight_decay: 0.0,
            ..ParamsAdamW::default()
        },
    )
    .unwrap();
    let mut noise = Noise::new(0);
    let first = g.loss(px, &mut noise).unwrap();
    let mut last = first.recon;
    for _ in 0..60 {
        let l = g.loss(px, &mut noise).unwrap();
        last = l.recon;
        opt.backward_step(&l.total).unwrap();
    }
    assert!(
        last < 0.5 * first.recon,
        "VAE reconstruction {} → {last}",
        first.recon
    );
}

#[test]
fn constant_conforms() {
    let g = GrounderConfig::Constant(ConstantConfig {
        d_g: 8,
        ..ConstantConfig::default()
    })
    .build(&Device::Cpu)
    .unwrap();
    check_grounder(g.as_ref(), &frames(3, 8)).unwrap();
    assert_eq!(g.vars().len(), 1);
}

#[test]
fn distilling_conforms_before_and_after_retirement() {
    let distill = DistillConfig {
        start_step: 10,
        tau: 1e9,
        patience: 2,
        lr: 1e-3,
    };
    let mut g = Distilling::new(
        teacher(8),
        &StudentConfig {
            d_g: 8,
            ..StudentConfig::small()
        },
        distill,
    )
    .unwrap();
    let obs = frames(3, 32);
    check_grounder(&g, &obs).unwrap();
    assert_eq!(g.cache().map(|c| c.generation()), Some(0));
    let teacher_c = values(&g.ground(&obs).unwrap());
    let px = obs.pixels.as_ref().unwrap().clone();
    let w_before = values(&g.teacher().projection().linear.w);
    assert_eq!(
        g.distill_step(&px, 5).unwrap(),
        DistillStep {
            loss: None,
            retired_now: false
        }
    );
    let s1 = g.distill_step(&px, 10).unwrap();
    assert!(s1.loss.is_some() && !s1.retired_now);
    assert_eq!(g.retired_at(), None);
    assert_eq!(
        values(&g.ground(&obs).unwrap()),
        teacher_c,
        "grounding changed before retirement"
    );
    let s2 = g.distill_step(&px, 11).unwrap();
    assert!(s2.retired_now);
    assert_eq!(g.retired_at(), Some(11));
    assert_eq!(
        values(&g.teacher().projection().linear.w),
        w_before,
        "distillation moved W_proj (sg violated)"
    );
    // after retirement the cache holds the student's outputs: generation 1, same width
    check_grounder(&g, &obs).unwrap();
    let cache = g.cache().expect("the student's outputs are cached");
    assert_eq!(cache.generation(), 1);
    let rows = cache.features(&obs).unwrap();
    assert_eq!(
        rows.dims()[1],
        FeatureCache::feature_dim(g.teacher()).max(8)
    );
    assert_eq!(
        values(&rows.narrow(1, 0, 8).unwrap()),
        values(&g.student().forward(&px).unwrap()),
        "the cached rows are not the student's outputs"
    );
    assert_ne!(
        values(&g.ground(&obs).unwrap()),
        teacher_c,
        "the student did not take over"
    );
    assert_eq!(g.vars().len(), 4, "the optimised list never changes");
    // after retirement only b_proj and the LN get gradients; W_proj and the student none
    let grads = g
        .ground(&obs)
        .unwrap()
        .sum_all()
        .unwrap()
        .backward()
        .unwrap();
    let vars = g.vars();
    assert!(
        grads.get(vars[0].as_tensor()).is_none(),
        "W_proj still trains"
    );
    assert!(vars[1..].iter().all(|v| grads.get(v.as_tensor()).is_some()));
    assert!(g
        .student()
        .vars()
        .iter()
        .all(|v| grads.get(v.as_tensor()).is_none()));
}

#[test]
fn student_learns_the_teacher_target() {
    let distill = DistillConfig {
        start_step: 0,
        tau: 1e-9,
        patience: 1,
        lr: 3e-3,
    };
    let mut g = Distilling::new(
        teacher(8),
        &StudentConfig {
            d_g: 8,
            channels: vec![8, 16],
            ..StudentConfig::small()
        },
        distill,
    )
    .unwrap();
    let px = frames(4, 28).pixels.unwrap();
    let first = g.distill_step(&px, 0).unwrap().loss.unwrap();
    let mut last = first;
    for s in 1..40 {
        last = g.distill_step(&px, s).unwrap().loss.unwrap();
    }
    assert!(last < 0.5 * first, "distillation loss {first} → {last}");
}

#[test]
fn distilling_through_the_trait_hooks() {
    let distill = DistillConfig {
        start_step: 100,
        tau: 1e9,
        patience: 2,
        lr: 1e-3,
    };
    let mut g = Distilling::new(
        teacher(8),
        &StudentConfig {
            d_g: 8,
            ..StudentConfig::small()
        },
        distill,
    )
    .unwrap();
    let obs = frames(2, 28);
    let mut noise = Noise::new(0);
    assert!(
        g.aux_loss(&obs, &mut noise).unwrap().is_none(),
        "distilling before start_step"
    );
    assert_eq!(g.vars().len(), 4);
    g.after_update(100, None).unwrap();
    let l = g
        .aux_loss(&obs, &mut noise)
        .unwrap()
        .expect("distillation loss after start_step");
    // the student trains with its own Adam on the update's gradients; vars() stays the same
    let student_before: Vec<Vec<f32>> = g
        .student()
        .vars()
        .iter()
        .map(|v| values(v.as_tensor()))
        .collect();
    g.step_own(&l.backward().unwrap()).unwrap();
    assert_eq!(g.vars().len(), 4);
    let moved = g
        .student()
        .vars()
        .iter()
        .zip(&student_before)
        .filter(|(v, b)| values(v.as_tensor()) != **b)
        .count();
    assert!(moved > 0, "step_own did not move the student");
    let v = f64::from(l.to_scalar::<f32>().unwrap());
    g.after_update(101, Some(v)).unwrap();
    assert_eq!(g.retired_at(), None);
    g.after_update(102, Some(v)).unwrap();
    assert_eq!(g.retired_at(), Some(102));
    assert!(g.aux_loss(&obs, &mut noise).unwrap().is_none());
}

/// The student's weights, its Adam moments and the schedule survive a checkpoint: a grounder
/// restored from `state_tensors` (before and after retirement) continues exactly.
#[test]
fn distilling_state_round_trips() {
    let make = || {
        Distilling::new(
            teacher(8),
            &StudentConfig {
                d_g: 8,
                channels: vec![8, 16],
                seed: 3,
                ..StudentConfig::small()
            },
            DistillConfig {
                start_step: 0,
                tau: 1e9,
                patience: 3,
                lr: 1e-3,
            },
        )
        .unwrap()
    };
    let obs = frames(2, 28);
    let mut noise = Noise::new(0);
    let step = |g: &mut Distilling, s: u64, noise: &mut Noise| {
        g.after_update(s, None).unwrap();
        if let Some(l) = g.aux_loss(&obs, noise).unwrap() {
            g.step_own(&l.backward().unwrap()).unwrap();
            let v = f64::from(l.to_scalar::<f32>().unwrap());
            g.after_update(s, Some(v)).unwrap();
        }
    };
    let (mut a, mut b) = (make(), make());
    for s in 0..2 {
        step(&mut a, s, &mut noise);
    }
    let saved: std::collections::HashMap<String, Tensor> =
        a.state_tensors("grounder.").unwrap().into_iter().collect();
    // b gets a's projection too (the agent restores vars() itself) and the saved state
    for (x, y) in b.vars().iter().zip(a.vars()) {
        x.set(y.as_tensor()).unwrap();
    }
    b.load_state_tensors("grounder.", &saved).unwrap();
    assert_eq!(b.criterion(), a.criterion());
    for s in 2..6 {
        step(&mut a, s, &mut Noise::new(s));
        step(&mut b, s, &mut Noise::new(s));
    }
    assert_eq!(
        a.retired_at(),
        Some(2),
        "retired after three losses below τ"
    );
    assert_eq!(b.retired_at(), a.retired_at());
    assert_eq!(
        values(&a.ground(&obs).unwrap()),
        values(&b.ground(&obs).unwrap())
    );
    let mut missing = saved.clone();
    missing.remove("grounder.distill_schedule");
    assert!(make().load_state_tensors("grounder.", &missing).is_err());
}

#[test]
fn msae_and_vae_report_their_own_losses() {
    let mut noise = Noise::new(0);
    let m = MsaeConfig::small(3).build(&Device::Cpu).unwrap();
    let obs = ObsBatch {
        window: Some(
            Noise::new(1)
                .randn((4, 16, 3), DType::F32, &Device::Cpu)
                .unwrap(),
        ),
        ..ObsBatch::default()
    };
    assert!(m.aux_loss(&obs, &mut noise).unwrap().is_some());
    let v = VaeConfig {
        width: 2,
        image_size: 16,
        latent: 8,
        d_g: 4,
        ..VaeConfig::small()
    }
    .build(&Device::Cpu)
    .unwrap();
    assert!(v.aux_loss(&frames(2, 16), &mut noise).unwrap().is_some());
    let c = ConstantConfig::default().build(&Device::Cpu).unwrap();
    // no loss of its own: it trains only through the world model
    assert!(c.training().is_none());
}
