use super::*;

#[test]
fn windows_never_cross_episodes() {
    let ep = |base: f32, len: usize| (0..len).map(|t| vec![base + t as f32]).collect::<Vec<_>>();
    let data =
        WindowDataset::from_episodes(&[ep(100.0, 3), ep(200.0, 5)], 4, &Device::Cpu).unwrap();
    assert_eq!(data.len(), 8);
    let w = data.windows.squeeze(2).unwrap().to_vec2::<f32>().unwrap();
    let v = data.valid.to_vec2::<f32>().unwrap();
    // First window of the second episode: three pads, then its own first state.
    assert_eq!(w[3], [0.0, 0.0, 0.0, 200.0]);
    assert_eq!(v[3], [0.0, 0.0, 0.0, 1.0]);
    assert_eq!(w[2], [0.0, 100.0, 101.0, 102.0]);
    assert_eq!(w[7], [201.0, 202.0, 203.0, 204.0]);
    assert!(w
        .iter()
        .zip(&v)
        .all(|(row, vr)| row.iter().zip(vr).all(|(x, m)| (*m == 0.0) == (*x == 0.0))));
}

#[test]
fn masked_l2_counts_masked_positions_only() {
    let dev = Device::Cpu;
    let recon = Tensor::zeros((1, 4, 2), DType::F32, &dev).unwrap();
    let t1 = Tensor::new(&[[[1f32, 1.0], [2.0, 2.0], [5.0, 5.0], [7.0, 7.0]]], &dev).unwrap();
    let t2 = Tensor::new(&[[[1f32, 1.0], [9.0, 9.0], [5.0, 5.0], [-3.0, 8.0]]], &dev).unwrap();
    let mask = Tensor::new(&[[1f32, 0.0, 1.0, 0.0]], &dev).unwrap();
    let a = masked_l2(&recon, &t1, &mask)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    let b = masked_l2(&recon, &t2, &mask)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert_eq!(a, b, "unmasked positions changed the loss");
    assert!((a - (1.0 + 25.0) / 2.0).abs() < 1e-6, "{a}");
    let none = Tensor::zeros((1, 4), DType::F32, &dev).unwrap();
    assert_eq!(
        masked_l2(&recon, &t1, &none)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap(),
        0.0
    );
}

#[test]
fn mask_rate_and_padding() {
    let g = MsaeConfig::small(3).build(&Device::Cpu).unwrap();
    let mut valid = vec![1f32; 64 * 16];
    for row in 0..64 {
        for k in 0..5 {
            valid[row * 16 + k] = 0.0;
        }
    }
    let valid = Tensor::from_vec(valid, (64, 16), &Device::Cpu).unwrap();
    let m = g.draw_mask(&valid, &mut Noise::new(3)).unwrap();
    let mv = m.to_vec2::<f32>().unwrap();
    assert!(
        mv.iter().all(|r| r[..5].iter().all(|x| *x == 0.0)),
        "padding was masked"
    );
    let rate = mv.iter().flatten().sum::<f32>() / (64.0 * 11.0);
    assert!((rate - 0.4).abs() < 0.06, "{rate}");
}

#[test]
fn padding_content_is_ignored() {
    let dev = Device::Cpu;
    let g = MsaeConfig::small(2).build(&dev).unwrap();
    let mut a = Noise::new(1).randn((2, 16, 2), DType::F32, &dev).unwrap();
    let valid = Tensor::from_vec(
        (0..32)
            .map(|i| if i % 16 < 6 { 0f32 } else { 1.0 })
            .collect(),
        (2, 16),
        &dev,
    )
    .unwrap();
    let e1 = g
        .embed(&a, Some(&valid))
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let junk = Noise::new(2).randn((2, 16, 2), DType::F32, &dev).unwrap();
    a = (a.broadcast_mul(&valid.unsqueeze(2).unwrap()).unwrap()
        + junk
            .broadcast_mul(&(1.0 - valid.unsqueeze(2).unwrap()).unwrap())
            .unwrap())
    .unwrap();
    let e2 = g
        .embed(&a, Some(&valid))
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    for (x, y) in e1.iter().zip(&e2) {
        assert!((x - y).abs() < 1e-5, "{x} vs {y}");
    }
}

/// The shared pass gives the loss of the two-pass path for the same mask, and c̃ from the masked
/// windows; with `masked_grounding` off the grounder runs the two passes.
#[test]
fn one_pass_gives_the_masked_loss_and_a_masked_embedding() {
    let dev = Device::Cpu;
    let g = MsaeConfig::small(3).build(&dev).unwrap();
    let w = Noise::new(4).randn((6, 16, 3), DType::F32, &dev).unwrap();
    let (c, shared) = g.embed_and_loss(&w, None, &mut Noise::new(9)).unwrap();
    let two = g.loss(&w, None, &mut Noise::new(9)).unwrap();
    let value = |t: &Tensor| t.to_scalar::<f32>().unwrap();
    assert_eq!(value(&shared.loss), value(&two.loss));
    assert_eq!(shared.masked, two.masked);
    assert!(shared.masked > 0);
    let unmasked = g.embed(&w, None).unwrap();
    assert_eq!(c.dims(), unmasked.dims());
    let gap = (&c - &unmasked)
        .unwrap()
        .abs()
        .unwrap()
        .max_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!(
        gap > 1e-4,
        "the masked embedding equals the unmasked one ({gap})"
    );

    let obs = ObsBatch {
        window: Some(w.clone()),
        ..ObsBatch::default()
    };
    let (c_t, loss) = g
        .ground_with_loss(&obs, &mut Noise::new(9))
        .unwrap()
        .unwrap();
    assert_eq!(c_t.dims(), [6, g.dim()]);
    assert_eq!(value(&loss), value(&two.loss));
    // gradients of c_t reach the encoder and the projection
    let grads = c_t.sqr().unwrap().sum_all().unwrap().backward().unwrap();
    for (name, v) in g.named_vars() {
        if name.starts_with("msae.embed") || name.starts_with("msae.out") {
            assert!(grads.get(v.as_tensor()).is_some(), "no gradient for {name}");
        }
    }

    let mut cfg = MsaeConfig::small(3);
    cfg.masked_grounding = false;
    let two_pass = cfg.build(&dev).unwrap();
    assert!(two_pass
        .ground_with_loss(&obs, &mut Noise::new(9))
        .unwrap()
        .is_none());
}
