use super::*;
use crate::simd::Kernel;

/// Strided GEMM views: a column block times a transpose, and out-of-bounds operands are
/// an error.
#[test]
fn gemm_reads_strided_views_and_checks_bounds() {
    // a = [[1, 2, 9], [3, 4, 9]] read as its first two columns, times [[1, 1], [0, 1]]ᵀ
    let a = [1.0, 2.0, 9.0, 3.0, 4.0, 9.0];
    let b = [1.0, 1.0, 0.0, 1.0];
    let mut c = [0.0f32; 4];
    let (lhs, rhs) = (MatRef::strided(&a, 2, 2, 3), MatRef::dense(&b, 2, 2).t());
    gemm(&mut c[..], lhs, rhs, Mode::Set, Threads::Pool).unwrap();
    assert_eq!(c, [3.0, 2.0, 7.0, 4.0]);
    gemm(&mut c[..], lhs, rhs, Mode::Add, Threads::Caller).unwrap();
    assert_eq!(c, [6.0, 4.0, 14.0, 8.0]);
    gemm(&mut c[..], lhs, rhs, Mode::Scaled(2.0), Threads::Halves).unwrap();
    assert_eq!(c, [6.0, 4.0, 14.0, 8.0]);
    let short = MatRef::dense(&a[..5], 2, 3);
    assert!(gemm(
        &mut c[..],
        short,
        MatRef::dense(&b, 2, 2),
        Mode::Set,
        Threads::Caller
    )
    .is_err());
    assert!(gemm(&mut c[..3], lhs, rhs, Mode::Set, Threads::Pool).is_err());
    // into a column block of a wider matrix
    let mut wide = [0.0f32; 6];
    gemm(
        Dst::strided(&mut wide[1..], 3),
        lhs,
        rhs,
        Mode::Set,
        Threads::Halves,
    )
    .unwrap();
    assert_eq!(wide, [0.0, 3.0, 2.0, 0.0, 7.0, 4.0]);
    assert!(gemm(
        Dst::strided(&mut wide[2..], 3),
        lhs,
        rhs,
        Mode::Set,
        Threads::Caller
    )
    .is_err());
}

/// Strides whose index arithmetic overflows a `usize` are an error in every build (before the
/// checked arithmetic a release build wrapped them into a passing bounds check), for views,
/// strided destinations and packed products.
#[test]
fn huge_strides_are_errors_not_wrapped_bounds() {
    let a = [1.0f32; 8];
    let mut c = [0.0f32; 4];
    let huge = usize::MAX / 2 + 2;
    let wrapped = MatRef {
        data: &a,
        rows: 3,
        cols: 2,
        row_stride: huge,
        col_stride: 1,
    };
    assert!(!wrapped.in_bounds());
    let rhs = MatRef::dense(&a[..4], 2, 2);
    for t in [Threads::Caller, Threads::Pool, Threads::Halves] {
        assert!(gemm(&mut c[..], wrapped, rhs, Mode::Set, t).is_err());
        assert!(gemm(&mut c[..], rhs, wrapped.t(), Mode::Set, t).is_err());
        assert!(gemm(Dst::strided(&mut c[..], huge), rhs, rhs, Mode::Set, t).is_err());
    }
    assert_eq!(extent(3, 2, huge, 1), None);
    assert_eq!(extent(0, 2, huge, 1), Some(0));
    assert_eq!(extent(2, 3, 4, 1), Some(7));
    let packed = Packed::new(MatRef::dense(&a[..4], 2, 2));
    let lhs = MatRef::dense(&a[..4], 2, 2);
    assert!(gemm(
        Dst::strided(&mut c[..], huge),
        lhs,
        &packed,
        Mode::Set,
        Threads::Caller
    )
    .is_err());
    assert!(gemm(
        &mut c[..],
        MatRef { rows: huge, ..lhs },
        &packed,
        Mode::Set,
        Threads::Caller
    )
    .is_err());
}

/// The packed kernel equals the `gemm` crate on every variant this CPU has, for widths
/// that are not multiples of a panel, rows not multiples of the 4-row tile, and both write
/// modes.
#[test]
fn packed_product_matches_gemm() {
    for variant in Kernel::supported_kernels() {
        packed_product_matches_gemm_on(variant);
    }
}

fn packed_product_matches_gemm_on(variant: Kernel) {
    let (mut same, mut total) = (0, 0);
    for &(m, k, n) in &[(7, 13, 150), (50, 31, 64), (3, 5, 1), (5, 70, 200)] {
        let x: Vec<f32> = (0..m * k)
            .map(|i| ((i * 7) % 13) as f32 / 6.0 - 1.0)
            .collect();
        let w: Vec<f32> = (0..k * n)
            .map(|i| ((i * 5) % 11) as f32 / 5.0 - 1.0)
            .collect();
        let wv = MatRef::dense(&w, k, n);
        let packed = Packed::for_kernel(wv, variant);
        for mode in [Mode::Set, Mode::Add] {
            let init: Vec<f32> = (0..m * n).map(|i| (i % 3) as f32).collect();
            let (mut a, mut b) = (init.clone(), init);
            gemm(
                &mut a,
                MatRef::dense(&x, m, k),
                &packed,
                mode,
                Threads::Halves,
            )
            .unwrap();
            gemm(&mut b, MatRef::dense(&x, m, k), wv, mode, Threads::Pool).unwrap();
            same += a
                .iter()
                .zip(&b)
                .filter(|(p, q)| p.to_bits() == q.to_bits())
                .count();
            total += a.len();
            for (p, q) in a.iter().zip(&b) {
                assert!(
                    (p - q).abs() < 1e-4 * (1.0 + q.abs()),
                    "{variant}, {m}×{k}×{n}: {p} vs {q}"
                );
            }
        }
    }
    // how often the packed kernel's rounding equals the `gemm` crate's (docs/benchmarks.md,
    // "Kernel variants")
    eprintln!("packed vs gemm [{variant}]: {same}/{total} values bit-equal");
}

/// Timing of the recurrence's largest product, packed against the `gemm` crate (run with
/// `--ignored --nocapture`; not a timed test).
#[test]
#[ignore]
fn packed_product_speed() {
    let (m, k, n) = (50, 548, 1536);
    let x = vec![0.5f32; m * k];
    let w = vec![0.25f32; k * n];
    let wv = MatRef::dense(&w, k, n);
    let packed = Packed::new(wv);
    let mut dst = vec![0.0f32; m * n];
    let flops = 2.0 * (m * n * k) as f64 * 200.0;
    for _ in 0..3 {
        let t0 = std::time::Instant::now();
        for _ in 0..200 {
            gemm(
                &mut dst,
                MatRef::dense(&x, m, k),
                &packed,
                Mode::Add,
                Threads::Halves,
            )
            .unwrap();
        }
        let packed_gf = flops / t0.elapsed().as_secs_f64() / 1e9;
        let t0 = std::time::Instant::now();
        for _ in 0..200 {
            gemm(
                &mut dst,
                MatRef::dense(&x, m, k),
                wv,
                Mode::Add,
                Threads::Halves,
            )
            .unwrap();
        }
        let split_gf = flops / t0.elapsed().as_secs_f64() / 1e9;
        println!("packed {packed_gf:.0} GFLOP/s, gemm crate split {split_gf:.0} GFLOP/s");
    }
}

/// [`gemm_new`] gives the bits of [`Mode::Set`] into a zeroed buffer on every thread choice,
/// for plain, transposed and strided views, above and below the size where the `gemm` crate
/// threads, and for empty and `k = 0` products; operands that do not fit are an error.
#[test]
fn gemm_new_matches_set_into_zeros() {
    let vals = |len: usize, seed: u32| -> Vec<f32> {
        (0..len)
            .map(|i| ((i as u32).wrapping_mul(2_654_435_761).wrapping_add(seed) >> 8) as f32)
            .map(|v| v / (1u32 << 24) as f32 - 0.5)
            .collect()
    };
    // (m, k, n): odd edges, a 16 × 16 product (the crate's small path) and one past 2²⁵
    for (m, k, n) in [
        (1, 1, 1),
        (7, 3, 5),
        (16, 16, 16),
        (50, 33, 130),
        (512, 256, 257),
    ] {
        let (a, b) = (vals(m * k + 3, 1), vals(k * n + 5, 2));
        let views = [
            (MatRef::dense(&a, m, k), MatRef::dense(&b, k, n)),
            (MatRef::dense(&a, k, m).t(), MatRef::dense(&b, n, k).t()),
            (
                MatRef::strided(&a[3..], m, k, k),
                MatRef::strided(&b[5..], k, n, n),
            ),
        ];
        for (lhs, rhs) in views {
            for t in [Threads::Caller, Threads::Pool, Threads::Halves] {
                let mut want = vec![0.0f32; m * n];
                gemm(&mut want, lhs, rhs, Mode::Set, t).unwrap();
                let got = gemm_new(lhs, rhs, t).unwrap();
                assert_eq!(got.len(), m * n);
                let same = got
                    .iter()
                    .zip(&want)
                    .all(|(g, w)| g.to_bits() == w.to_bits());
                assert!(same, "({m}, {k}, {n}) on {t:?}");
            }
        }
    }
    let a = [1.0f32; 6];
    let none = MatRef::dense(&a, 3, 0);
    assert_eq!(
        gemm_new(none, MatRef::dense(&a, 0, 2), Threads::Pool).unwrap(),
        [0.0; 6]
    );
    assert!(gemm_new(
        MatRef::dense(&a, 0, 3),
        MatRef::dense(&a, 3, 2),
        Threads::Caller
    )
    .unwrap()
    .is_empty());
    assert!(gemm_new(
        MatRef::dense(&a, 2, 3),
        MatRef::dense(&a, 2, 3),
        Threads::Pool
    )
    .is_err());
    assert!(gemm_new(
        MatRef::dense(&a[..5], 2, 3),
        MatRef::dense(&a, 3, 2),
        Threads::Caller
    )
    .is_err());
}
