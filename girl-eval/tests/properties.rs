//! Invariants of the statistics, checked by proptest on generated score matrices.
//!
//! Bootstrap sizes are small (a few hundred resamples): these properties hold for any number
//! of resamples, and small sizes keep the debug-build test fast.

use girl_eval::metrics::{probability_of_improvement, task_probability_of_improvement};
use girl_eval::{Aggregate, Bootstrap, IntervalMethod, ScoreMatrix};
use proptest::prelude::*;

/// A runs × tasks matrix with values on a coarse grid (so ties happen) or continuous.
fn matrix(max_runs: usize, max_tasks: usize) -> impl Strategy<Value = ScoreMatrix> {
    (1..=max_runs, 1..=max_tasks, any::<bool>()).prop_flat_map(|(runs, tasks, coarse)| {
        let value = if coarse {
            (0..8i32).prop_map(|v| v as f64 / 4.0).boxed()
        } else {
            (-2.0..3.0f64).boxed()
        };
        proptest::collection::vec(proptest::collection::vec(value, runs), tasks).prop_map(|cols| {
            ScoreMatrix::new(
                cols.into_iter()
                    .enumerate()
                    .map(|(t, c)| (format!("t{t}"), c)),
            )
            .unwrap()
        })
    })
}

/// Two matrices with the same tasks and possibly different run counts.
fn pair() -> impl Strategy<Value = (ScoreMatrix, ScoreMatrix)> {
    (1..=6usize, 1..=6usize, 1..=5usize).prop_flat_map(|(rx, ry, tasks)| {
        let col = |runs| proptest::collection::vec((0..6i32).prop_map(|v| v as f64 / 5.0), runs);
        (
            proptest::collection::vec(col(rx), tasks),
            proptest::collection::vec(col(ry), tasks),
        )
            .prop_map(|(a, b)| {
                let mk = |cols: Vec<Vec<f64>>| {
                    ScoreMatrix::new(
                        cols.into_iter()
                            .enumerate()
                            .map(|(t, c)| (format!("t{t}"), c)),
                    )
                    .unwrap()
                };
                (mk(a), mk(b))
            })
    })
}

fn shuffled(m: &ScoreMatrix, seed: u64) -> ScoreMatrix {
    // A deterministic permutation of the runs of every task and of the tasks.
    let mut tasks: Vec<(String, Vec<f64>)> = (0..m.num_tasks())
        .map(|t| {
            let mut col = m.task(t).to_vec();
            let n = col.len();
            for i in (1..n).rev() {
                let j = ((seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(i as u64 * 1442695040888963407))
                    >> 33) as usize
                    % (i + 1);
                col.swap(i, j);
            }
            (m.task_names()[t].clone(), col)
        })
        .collect();
    tasks.reverse();
    ScoreMatrix::new(tasks).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn pi_is_complementary((x, y) in pair()) {
        let a = probability_of_improvement(&x, &y).unwrap();
        let b = probability_of_improvement(&y, &x).unwrap();
        prop_assert!((a + b - 1.0).abs() < 1e-12, "P(X>Y) = {a}, P(Y>X) = {b}");
        for t in 0..x.num_tasks() {
            let s = task_probability_of_improvement(x.task(t), y.task(t)) + task_probability_of_improvement(y.task(t), x.task(t));
            prop_assert!((s - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn iqm_is_within_range_and_order_free(m in matrix(8, 6), seed in any::<u64>()) {
        let iqm = Aggregate::Iqm.compute(&m);
        let min = m.values().iter().copied().fold(f64::INFINITY, f64::min);
        let max = m.values().iter().copied().fold(f64::NEG_INFINITY, f64::max);
        prop_assert!(iqm >= min - 1e-12 && iqm <= max + 1e-12, "IQM {iqm} outside [{min}, {max}]");
        let again = Aggregate::Iqm.compute(&shuffled(&m, seed));
        prop_assert!((iqm - again).abs() <= 1e-12 * iqm.abs().max(1.0), "{iqm} vs {again} after reordering");
    }

    #[test]
    fn intervals_contain_the_point_estimate(m in matrix(6, 5), seed in 0..1000u64) {
        let bs = Bootstrap { reps: 400, seed, ..Bootstrap::default() };
        for (a, ci) in Aggregate::ALL.iter().zip(bs.aggregates(&m, &Aggregate::ALL, 0).unwrap()) {
            prop_assert!(ci.lo <= ci.point + 1e-12 && ci.point <= ci.hi + 1e-12, "{a:?}: {ci:?}");
        }
    }

    #[test]
    fn pi_intervals_contain_the_point_estimate((x, y) in pair(), seed in 0..1000u64) {
        let bs = Bootstrap { reps: 400, seed, ..Bootstrap::default() };
        let ci = bs.probability_of_improvement(&x, &y).unwrap();
        prop_assert!(ci.lo <= ci.point + 1e-12 && ci.point <= ci.hi + 1e-12, "{ci:?}");
        prop_assert!(ci.lo >= 0.0 && ci.hi <= 1.0);
    }

    #[test]
    fn larger_confidence_is_never_narrower(m in matrix(6, 5), seed in 0..1000u64, c1 in 0.5..0.98f64, dc in 0.0..0.019f64) {
        let c2 = c1 + dc;
        for method in [IntervalMethod::Percentile, IntervalMethod::Bca] {
            let narrow = Bootstrap { reps: 300, seed, confidence: c1, method };
            let wide = Bootstrap { confidence: c2, ..narrow.clone() };
            for a in Aggregate::ALL {
                // BCa is undefined for some data (constant scores, one run): skip those.
                let (Ok(n), Ok(w)) = (narrow.aggregate(&m, a), wide.aggregate(&m, a)) else { continue };
                prop_assert!(w.lo <= n.lo + 1e-12 && w.hi >= n.hi - 1e-12, "{method:?} {a:?}: {c1} → {n:?}, {c2} → {w:?}");
            }
        }
    }
}
