use super::*;
use candle_core::{DType, Device, Var};
use girl_traits::Noise;

fn close(a: &Tensor, b: &Tensor) -> f64 {
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f64>()
        .unwrap()
}

#[test]
fn conv_matches_candles_conv2d() {
    let dev = Device::Cpu;
    let mut noise = Noise::new(0);
    let x = noise.randn((2, 3, 8, 8), DType::F64, &dev).unwrap();
    let w = noise.randn((5, 3, 4, 4), DType::F64, &dev).unwrap();
    let b = noise.randn(5, DType::F64, &dev).unwrap();
    let want = x
        .conv2d(&w, 1, 2, 1, 1)
        .unwrap()
        .broadcast_add(&b.reshape((1, 5, 1, 1)).unwrap())
        .unwrap();
    let got = conv2d_nhwc(&x.permute((0, 2, 3, 1)).unwrap(), &w, &b, 2, 1)
        .unwrap()
        .permute((0, 3, 1, 2))
        .unwrap();
    assert!(close(&want, &got) < 1e-10);
}

#[test]
fn transposed_conv_matches_candles() {
    let dev = Device::Cpu;
    let mut noise = Noise::new(1);
    let x = noise.randn((2, 4, 3, 3), DType::F64, &dev).unwrap();
    let w = noise.randn((4, 2, 4, 4), DType::F64, &dev).unwrap();
    let b = noise.randn(2, DType::F64, &dev).unwrap();
    let want = x
        .conv_transpose2d(&w, 1, 0, 2, 1)
        .unwrap()
        .broadcast_add(&b.reshape((1, 2, 1, 1)).unwrap())
        .unwrap();
    let got = conv_transpose2d_nhwc(&x.permute((0, 2, 3, 1)).unwrap(), &w, &b, 2, 1)
        .unwrap()
        .permute((0, 3, 1, 2))
        .unwrap();
    assert_eq!(got.dims(), [2, 2, 6, 6]);
    assert!(close(&want, &got) < 1e-10);
}

fn grads_of(
    f: impl Fn(&Tensor, &Tensor) -> Tensor,
    x: &Var,
    w: &Var,
    gy: &Tensor,
) -> (Tensor, Tensor) {
    let y = f(x.as_tensor(), w.as_tensor());
    let g = (y * gy).unwrap().sum_all().unwrap().backward().unwrap();
    (
        g.get(x.as_tensor()).unwrap().clone(),
        g.get(w.as_tensor()).unwrap().clone(),
    )
}

#[test]
fn conv_gradients_match_candles() {
    let dev = Device::Cpu;
    let mut noise = Noise::new(3);
    let x = Var::from_tensor(&noise.randn((3, 8, 8, 2), DType::F64, &dev).unwrap()).unwrap();
    let w = Var::from_tensor(&noise.randn((4, 2, 4, 4), DType::F64, &dev).unwrap()).unwrap();
    let b = Tensor::zeros(4, DType::F64, &dev).unwrap();
    let gy = noise.randn((3, 4, 4, 4), DType::F64, &dev).unwrap();
    let ours = grads_of(|x, w| conv2d_nhwc(x, w, &b, 2, 1).unwrap(), &x, &w, &gy);
    let theirs = grads_of(
        |x, w| {
            x.permute((0, 3, 1, 2))
                .unwrap()
                .conv2d(w, 1, 2, 1, 1)
                .unwrap()
                .permute((0, 2, 3, 1))
                .unwrap()
        },
        &x,
        &w,
        &gy,
    );
    assert!(close(&ours.0, &theirs.0) < 1e-9 && close(&ours.1, &theirs.1) < 1e-9);

    // transposed: x [3, 4, 4, 4] → [3, 8, 8, 2]
    let xt = Var::from_tensor(&noise.randn((3, 4, 4, 4), DType::F64, &dev).unwrap()).unwrap();
    let b2 = Tensor::zeros(2, DType::F64, &dev).unwrap();
    let gy2 = noise.randn((3, 8, 8, 2), DType::F64, &dev).unwrap();
    let wt = Var::from_tensor(&noise.randn((4, 2, 4, 4), DType::F64, &dev).unwrap()).unwrap();
    let ours = grads_of(
        |x, w| conv_transpose2d_nhwc(x, w, &b2, 2, 1).unwrap(),
        &xt,
        &wt,
        &gy2,
    );
    // reference by adjointness: convT(x; w) is the input-gradient of conv with kernel w
    let y = conv_transpose2d_nhwc(xt.as_tensor(), wt.as_tensor(), &b2, 2, 1).unwrap();
    let want = xt
        .as_tensor()
        .permute((0, 3, 1, 2))
        .unwrap()
        .conv_transpose2d(wt.as_tensor(), 1, 0, 2, 1)
        .unwrap()
        .permute((0, 2, 3, 1))
        .unwrap();
    assert!(close(&y, &want) < 1e-9);
    // d<convT(x), gy>/dx = conv(gy) with the same kernel; check numerically against candle's conv2d
    let gx_want = gy2
        .permute((0, 3, 1, 2))
        .unwrap()
        .conv2d(wt.as_tensor(), 1, 2, 1, 1)
        .unwrap()
        .permute((0, 2, 3, 1))
        .unwrap();
    assert!(close(&ours.0, &gx_want) < 1e-9);
    // weight gradient by finite differences on one entry
    let e = 1e-6;
    let idx = [1usize, 0, 2, 3];
    let mut wv = wt
        .as_tensor()
        .flatten_all()
        .unwrap()
        .to_vec1::<f64>()
        .unwrap();
    let flat_i = ((idx[0] * 2 + idx[1]) * 4 + idx[2]) * 4 + idx[3];
    let f = |wv: &Vec<f64>| {
        let w = Tensor::from_vec(wv.clone(), (4, 2, 4, 4), &dev).unwrap();
        (conv_transpose2d_nhwc(xt.as_tensor(), &w, &b2, 2, 1).unwrap() * &gy2)
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f64>()
            .unwrap()
    };
    wv[flat_i] += e;
    let up = f(&wv);
    wv[flat_i] -= 2.0 * e;
    let down = f(&wv);
    let fd = (up - down) / (2.0 * e);
    let an = ours.1.flatten_all().unwrap().to_vec1::<f64>().unwrap()[flat_i];
    assert!((fd - an).abs() < 1e-5, "{fd} vs {an}");
}

#[test]
fn chunked_convolutions_equal_whole_batch_ones() {
    assert_eq!(chunk_ranges(10, 5, 4), vec![(0, 2), (2, 2), (4, 1)]);
    assert_eq!(chunk_ranges(CHUNK_ELEMS, 3, 1), vec![(0, 3)]);
    assert_eq!(chunk_ranges(10, 2, 40), vec![(0, 1), (1, 1)]);
    // a chunked convolution (one image per chunk) equals the whole-batch one, forward and back
    let dev = Device::Cpu;
    let mut noise = Noise::new(9);
    let x = Var::from_tensor(&noise.randn((3, 8, 8, 2), DType::F64, &dev).unwrap()).unwrap();
    let w = Var::from_tensor(&noise.randn((4, 2, 4, 4), DType::F64, &dev).unwrap()).unwrap();
    let gy = noise.randn((3, 4, 4, 4), DType::F64, &dev).unwrap();
    let run = |chunk| {
        grads_of(
            |x, w| {
                x.apply_op2(
                    w,
                    ConvOp {
                        stride: 2,
                        pad: 1,
                        chunk,
                    },
                )
                .unwrap()
            },
            &x,
            &w,
            &gy,
        )
    };
    let (a, b) = (run(1), run(CHUNK_ELEMS));
    assert!(close(&a.0, &b.0) < 1e-12 && close(&a.1, &b.1) < 1e-12);
    let xt = Var::from_tensor(&noise.randn((3, 4, 4, 4), DType::F64, &dev).unwrap()).unwrap();
    let gy2 = noise.randn((3, 8, 8, 2), DType::F64, &dev).unwrap();
    let run = |chunk| {
        grads_of(
            |x, w| {
                x.apply_op2(
                    w,
                    ConvTransposeOp {
                        stride: 2,
                        pad: 1,
                        chunk,
                    },
                )
                .unwrap()
            },
            &xt,
            &w,
            &gy2,
        )
    };
    let (a, b) = (run(1), run(CHUNK_ELEMS));
    assert!(close(&a.0, &b.0) < 1e-12 && close(&a.1, &b.1) < 1e-12);
}

#[test]
fn im2col_and_col2im_are_adjoint_and_back_propagate() {
    let dev = Device::Cpu;
    let mut noise = Noise::new(2);
    let x = Var::from_tensor(&noise.randn((2, 6, 6, 3), DType::F64, &dev).unwrap()).unwrap();
    let op = Im2col {
        k: 4,
        stride: 2,
        pad: 1,
    };
    let cols = x.as_tensor().apply_op1(op).unwrap();
    let y = noise.randn(cols.dims(), DType::F64, &dev).unwrap();
    let back = y
        .apply_op1(Col2im {
            k: 4,
            stride: 2,
            pad: 1,
            h: 6,
            w: 6,
        })
        .unwrap();
    let lhs = (&cols * &y)
        .unwrap()
        .sum_all()
        .unwrap()
        .to_scalar::<f64>()
        .unwrap();
    let rhs = (x.as_tensor() * &back)
        .unwrap()
        .sum_all()
        .unwrap()
        .to_scalar::<f64>()
        .unwrap();
    assert!((lhs - rhs).abs() < 1e-9, "{lhs} vs {rhs}");
    // d<im2col(x), y>/dx = col2im(y)
    let grads = (&cols * &y).unwrap().sum_all().unwrap().backward().unwrap();
    assert!(close(grads.get(x.as_tensor()).unwrap(), &back) < 1e-12);
}
