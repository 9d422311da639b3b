use super::*;
use crate::cpu::max_rel_diff;
use candle_core::{DType, Device, Var};
use girl_traits::Noise;

/// A layer's parameters as variables, drawn around PyTorch-like magnitudes (LayerNorm
/// parameters off their identity, so that their gradients are exercised).
fn params(noise: &mut Noise, d: usize, ff: usize) -> Vec<Var> {
    let dev = Device::Cpu;
    let shapes = EncoderDims {
        d,
        ff,
        heads: 1,
        eps: 1e-5,
    }
    .shapes();
    shapes
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let t = noise.randn(s.as_slice(), DType::F32, &dev).unwrap();
            let t = match i {
                0 | 6 => t.affine(0.1, 1.0).unwrap(),
                _ if s.len() == 2 => t.affine(1.0 / (s[0] as f64).sqrt(), 0.0).unwrap(),
                _ => t.affine(0.1, 0.0).unwrap(),
            };
            Var::from_tensor(&t).unwrap()
        })
        .collect()
}

fn view(v: &[Var]) -> EncoderParams<'_> {
    let t = |i: usize| v[i].as_tensor();
    EncoderParams {
        ln1: (t(0), t(1)),
        qkv: (t(2), t(3)),
        out: (t(4), t(5)),
        ln2: (t(6), t(7)),
        ff1: (t(8), t(9)),
        ff2: (t(10), t(11)),
    }
}

/// The fused layer against its composition of ops: values and the gradients of the input and
/// of every parameter, with padded windows, for the MSAE's sizes and one no kernel is sized
/// for, over more windows than one block.
#[test]
fn fused_layer_matches_its_composition() {
    let dev = Device::Cpu;
    let mut noise = Noise::new(5);
    for (n, w, d, ff, heads) in [(70, 16, 32, 64, 4), (37, 16, 64, 256, 4), (9, 5, 12, 20, 3)] {
        let dims = EncoderDims {
            d,
            ff,
            heads,
            eps: 1e-5,
        };
        let vars = params(&mut noise, d, ff);
        let x = Var::from_tensor(&noise.randn((n, w, d), DType::F32, &dev).unwrap()).unwrap();
        let bias: Vec<f32> = (0..n * w)
            .map(|i| if (i % w) < (i / w) % 4 { -1e9 } else { 0.0 })
            .collect();
        let bias = Tensor::from_vec(bias, (n, w), &dev).unwrap();
        let r = noise.randn((n, w, d), DType::F32, &dev).unwrap();
        // the op itself, whatever `set_fused_ops` says
        let packed = dims.pack(&view(&vars)).unwrap();
        let yf = x
            .as_tensor()
            .apply_op3(&packed, &bias, EncoderLayer::new(dims, true))
            .unwrap();
        let yo = encoder_layer_ops(x.as_tensor(), &view(&vars), &bias, dims).unwrap();
        let ev = max_rel_diff(&yf, &yo);
        let gf = (&yf * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let go = (&yo * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let mut worst = max_rel_diff(
            gf.get(x.as_tensor()).unwrap(),
            go.get(x.as_tensor()).unwrap(),
        );
        for (i, v) in vars.iter().enumerate() {
            let e = max_rel_diff(
                gf.get(v.as_tensor()).unwrap(),
                go.get(v.as_tensor()).unwrap(),
            );
            assert!(
                e < 1e-4,
                "{n}×{w}×{d}: parameter {i}'s gradient differs by {e}"
            );
            worst = worst.max(e);
        }
        eprintln!("encoder layer {n}×{w}×{d}: values {ev:.1e}, gradients {worst:.1e}");
        assert!(ev < 1e-5 && worst < 1e-4, "values {ev}, gradients {worst}");
    }
}

/// Wrong sizes are errors, and a backward pass needs the activations of its forward pass.
#[test]
fn bad_sizes_are_errors() {
    let dev = Device::Cpu;
    let mut noise = Noise::new(6);
    let dims = EncoderDims {
        d: 8,
        ff: 16,
        heads: 2,
        eps: 1e-5,
    };
    let vars = params(&mut noise, 8, 16);
    let x = noise.randn((3, 4, 8), DType::F32, &dev).unwrap();
    let bias = Tensor::zeros((3, 4), DType::F32, &dev).unwrap();
    assert!(encoder_layer(
        &x,
        &view(&vars),
        &Tensor::zeros((3, 5), DType::F32, &dev).unwrap(),
        dims
    )
    .is_err());
    assert!(encoder_layer(&x, &view(&vars), &bias, EncoderDims { heads: 3, ..dims }).is_err());
    assert!(encoder_layer(&x, &view(&vars), &bias, EncoderDims { d: 16, ..dims }).is_err());
    let packed = dims.pack(&view(&vars)).unwrap();
    let x = Var::from_tensor(&x).unwrap();
    let y = x
        .as_tensor()
        .apply_op3(&packed, &bias, EncoderLayer::new(dims, false))
        .unwrap();
    assert!(y.sum_all().unwrap().backward().is_err());
}
