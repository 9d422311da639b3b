//! Gradients through candle's backward pass, which the workspace takes from the patched copy
//! in `vendor/candle-core` (the first gradient to reach a node is stored, not added into
//! zeros; vendor/README.md): every rule the patch touched, with one and with several consumers
//! of a node, against gradients written out by hand.

use candle_core::{Device, Tensor, Var};

fn close(got: &Tensor, want: &[f32], what: &str) {
    let got = got.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= 1e-5 * (1.0 + w.abs()),
            "{what}[{i}]: got {g}, want {w}"
        );
    }
}

#[test]
fn accumulated_gradients_match_hand_written_ones() {
    let dev = Device::Cpu;
    let xs = [0.3f32, -1.2, 2.0, 0.7];
    let as_ = [1.5f32, 0.5, -2.0, 0.25];
    let x = Var::new(&xs, &dev).unwrap();
    let a = Var::new(&as_, &dev).unwrap();
    let (xt, at) = (x.as_tensor(), a.as_tensor());
    // x feeds five terms (fan-in on x), a three; subtraction, negation, tanh, division, a sum
    // over a broadcast, exp and a narrow each reach a node first once
    let y = ((xt * at).unwrap() - xt).unwrap();
    let y = (y + xt.tanh().unwrap()).unwrap();
    let y = (y - (xt / at).unwrap()).unwrap();
    let y = (y + xt.neg().unwrap().exp().unwrap()).unwrap();
    let s = at.sum_keepdim(0).unwrap().broadcast_as(4).unwrap();
    let y = (y + s).unwrap();
    let y = Tensor::cat(
        &[&y.narrow(0, 0, 2).unwrap(), &y.narrow(0, 2, 2).unwrap()],
        0,
    )
    .unwrap();
    let grads = y.sum_all().unwrap().backward().unwrap();
    let dx: Vec<f32> = xs
        .iter()
        .zip(&as_)
        .map(|(&x, &a)| a - 1.0 + (1.0 - x.tanh().powi(2)) - 1.0 / a - (-x).exp())
        .collect();
    let outputs = 4.0f32; // every a_j reaches each of the 4 outputs through the sum
    let da: Vec<f32> = xs
        .iter()
        .zip(&as_)
        .map(|(&x, &a)| x + x / (a * a) + outputs)
        .collect();
    close(grads.get(xt).unwrap(), &dx, "dx");
    close(grads.get(at).unwrap(), &da, "da");
    // a node with one consumer: the stored gradient is the rule's own, contiguous
    let z = Var::new(&[[1.0f32, 2.0], [3.0, 4.0]], &dev).unwrap();
    let g = (z.as_tensor().t().unwrap() * 3.0)
        .unwrap()
        .sum_all()
        .unwrap()
        .backward()
        .unwrap();
    let gz = g.get(z.as_tensor()).unwrap();
    assert!(gz.is_contiguous());
    close(gz, &[3.0; 4], "dz");
}
