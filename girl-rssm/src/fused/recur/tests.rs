use candle_core::{DType, Device, Tensor, Var};
use girl_traits::Noise;

use crate::model::RollPath;
use crate::{ObsConfig, Posterior, Rssm, RssmConfig};

use girl_nn::cpu::max_rel_diff as max_rel;

/// The fused op and the loop of candle ops give the same outputs and the same gradient for
/// every variable and for the embedding, with episode starts inside the sequences.
#[test]
fn fused_roll_matches_the_op_loop_in_value_and_gradient() {
    let dev = Device::Cpu;
    let mut cfg = RssmConfig::small(ObsConfig::state(5), 3);
    cfg.deter = 24;
    cfg.stoch = 6;
    cfg.hidden = 20;
    let model = Rssm::new(cfg.clone(), &dev, 3).unwrap();
    let (b, t) = (4, 7);
    let mut noise = Noise::new(9);
    let embed = Var::from_tensor(
        &noise
            .randn((b * t, cfg.embed_dim()), DType::F32, &dev)
            .unwrap(),
    )
    .unwrap();
    let actions = noise.randn((b, t, 3), DType::F32, &dev).unwrap();
    let mut first = vec![0f32; b * t];
    first[0] = 1.0;
    first[t + 3] = 1.0; // a reset inside sequence 1
    first[2 * t + 1] = 1.0;
    let is_first = Tensor::from_vec(first, (b, t), &dev).unwrap();
    let weights: Vec<Tensor> = (0..4)
        .map(|i| {
            let w = if i == 0 { cfg.deter } else { cfg.stoch };
            noise.randn((b, t, w), DType::F32, &dev).unwrap()
        })
        .collect();
    let run = |path: RollPath| -> (Posterior, candle_core::backprop::GradStore) {
        let post = model
            .observe_embedded_with(
                embed.as_tensor(),
                &actions,
                &is_first,
                (b, t),
                &mut Noise::new(4),
                path,
            )
            .unwrap();
        let outs = [&post.h, &post.z, post.dist.mean(), post.dist.std()];
        let mut loss = Tensor::new(0f32, &dev).unwrap();
        for (o, w) in outs.iter().zip(&weights) {
            loss = (loss + (*o * w).unwrap().sum_all().unwrap()).unwrap();
        }
        let grads = loss.backward().unwrap();
        (post, grads)
    };
    let (pf, gf) = run(RollPath::Fused);
    let (po, go) = run(RollPath::Ops);
    let (mut worst_out, mut worst_grad) = (0.0f32, 0.0f32);
    for (a, b) in [
        (&pf.h, &po.h),
        (&pf.z, &po.z),
        (pf.dist.mean(), po.dist.mean()),
        (pf.dist.std(), po.dist.std()),
    ] {
        let e = max_rel(a, b);
        worst_out = worst_out.max(e);
        assert!(e < 1e-5, "outputs differ: {e}");
    }
    let mut checked = 0;
    for (name, var) in model.vars() {
        match (gf.get(var.as_tensor()), go.get(var.as_tensor())) {
            (Some(a), Some(b)) => {
                let e = max_rel(a, b);
                worst_grad = worst_grad.max(e);
                assert!(e < 1e-4, "gradient of {name} differs: {e}");
                checked += 1;
            }
            (None, None) => {}
            (a, b) => panic!("{name}: fused {} vs ops {}", a.is_some(), b.is_some()),
        }
    }
    // the GRU, the three posterior layers and the embedding
    assert!(checked >= 6, "only {checked} variables had gradients");
    let e = max_rel(
        gf.get(embed.as_tensor()).unwrap(),
        go.get(embed.as_tensor()).unwrap(),
    );
    assert!(e < 1e-4, "embedding gradient differs: {e}");
    // the margins per kernel variant (docs/benchmarks.md, "Kernel variants")
    eprintln!(
        "roll parity [{}]: outputs {worst_out:.1e} (< 1e-5), gradients {:.1e} (< 1e-4)",
        girl_nn::simd::kernel(),
        worst_grad.max(e)
    );
}
