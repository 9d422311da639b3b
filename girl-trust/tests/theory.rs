//! Property tests of the paper's theory statements on random tabular MDPs and Gaussians, and
//! regression tests for the statements that are false as printed.

use std::f64::consts::PI;

use faer::Mat;
use girl_trust::theory::{
    bellman_ipm, corrected_regret_bound, expected_ipm, gaussian_tv, gaussian_tv_1d,
    imagined_return_bound, imagined_return_slack, ipm_unit_ball, kl_diag_gaussian, kl_divergence,
    occupancy_only_claim, pdl_gap_as_stated, performance_difference, phase_threshold, pinsker,
    regret, simulation_lemma, surrogate_as_stated, surrogate_pinsker, surrogate_talagrand,
    talagrand, total_variation, w1_gaussian_1d, w2_diag_gaussian, DiagGaussian, Policy, TabularMdp,
    TheoryError,
};
use proptest::collection::vec;
use proptest::prelude::*;

const CASES: u32 = 1024;

/// A true MDP, a learned model made by mixing its rows with random ones, and inputs to evaluate.
#[derive(Debug, Clone)]
struct Case {
    m: TabularMdp,
    m_hat: TabularMdp,
    rho0: Vec<f64>,
    pi: Policy,
    pi_prime: Policy,
    /// Entries in [-1, 1], to be scaled by `R_max/(1-γ)`.
    v_unit: Vec<f64>,
}

/// Normalises consecutive chunks of `raw` into probability rows; cubing skews them.
fn rows(raw: &[f64], width: usize) -> Vec<Vec<f64>> {
    raw.chunks(width)
        .map(|chunk| {
            let w: Vec<f64> = chunk.iter().map(|x| x * x * x + 1e-6).collect();
            let total: f64 = w.iter().sum();
            w.iter().map(|x| x / total).collect()
        })
        .collect()
}

/// The raw draws behind a [`Case`]: uniforms to be normalised into rows, rewards and `λ`.
struct Raw {
    s: usize,
    a: usize,
    gamma: f64,
    p: Vec<f64>,
    r: Vec<f64>,
    q: Vec<f64>,
    lambda: f64,
    rho0: Vec<f64>,
    pi: Vec<f64>,
    pi_prime: Vec<f64>,
    v_unit: Vec<f64>,
}

fn build_case(raw: Raw) -> Case {
    let Raw {
        s,
        a,
        gamma,
        p: p_raw,
        r,
        q: q_raw,
        lambda,
        rho0: rho_raw,
        pi: pi_raw,
        pi_prime: pi2_raw,
        v_unit,
    } = raw;
    let p = rows(&p_raw, s);
    let q = rows(&q_raw, s);
    let m = TabularMdp::from_fn(
        s,
        a,
        |si, ai, s2| p[si * a + ai][s2],
        |si, ai| r[si * a + ai],
        gamma,
    )
    .unwrap();
    let p_hat = Mat::from_fn(s * a, s, |row, s2| {
        (1.0 - lambda) * p[row][s2] + lambda * q[row][s2]
    });
    let m_hat = m.with_transitions(p_hat.as_ref()).unwrap();
    let (pi, pi2) = (rows(&pi_raw, a), rows(&pi2_raw, a));
    Case {
        m,
        m_hat,
        rho0: rows(&rho_raw, s).remove(0),
        pi: Policy::from_fn(s, a, |si, ai| pi[si][ai]).unwrap(),
        pi_prime: Policy::from_fn(s, a, |si, ai| pi2[si][ai]).unwrap(),
        v_unit: v_unit[..s].to_vec(),
    }
}

fn case() -> impl Strategy<Value = Case> {
    (2..=6usize, 2..=4usize)
        .prop_flat_map(|(s, a)| {
            (
                Just(s),
                Just(a),
                0.5..=0.99f64,
                vec(0.0..1.0f64, s * a * s),
                vec(-1.0..=1.0f64, s * a),
                vec(0.0..1.0f64, s * a * s),
                0.0..0.5f64,
                vec(0.0..1.0f64, s),
                vec(0.0..1.0f64, s * a),
                vec(0.0..1.0f64, s * a),
                vec(-1.0..=1.0f64, 6),
            )
        })
        .prop_map(
            |(s, a, gamma, p, r, q, lambda, rho0, pi, pi_prime, v_unit)| {
                build_case(Raw {
                    s,
                    a,
                    gamma,
                    p,
                    r,
                    q,
                    lambda,
                    rho0,
                    pi,
                    pi_prime,
                    v_unit,
                })
            },
        )
}

fn distribution_pair() -> impl Strategy<Value = (Vec<f64>, Vec<f64>)> {
    (2..=8usize)
        .prop_flat_map(|n| (vec(0.0..1.0f64, n), vec(0.0..1.0f64, n)))
        .prop_map(|(p, q)| {
            let n = p.len();
            (rows(&p, n).remove(0), rows(&q, n).remove(0))
        })
}

fn diag_gaussian(dim: usize) -> impl Strategy<Value = DiagGaussian> {
    (vec(-3.0..3.0f64, dim), vec(0.01..4.0f64, dim))
        .prop_map(|(m, v)| DiagGaussian::new(m, v).unwrap())
}

fn gaussian_pair() -> impl Strategy<Value = (DiagGaussian, DiagGaussian)> {
    (1..=4usize).prop_flat_map(|d| (diag_gaussian(d), diag_gaussian(d)))
}

/// `(μ_p, σ²_p, μ_q, σ²_q)` in one dimension.
fn scalar_pair() -> impl Strategy<Value = (f64, f64, f64, f64)> {
    (-3.0..3.0f64, 0.01..4.0f64, -3.0..3.0f64, 0.01..4.0f64)
}

/// Composite Simpson rule of `f` over `[lo, hi]` with `n` (even) intervals.
fn simpson(f: impl Fn(f64) -> f64, lo: f64, hi: f64, n: usize) -> f64 {
    let h = (hi - lo) / n as f64;
    let inner: f64 = (1..n)
        .map(|i| f(lo + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 })
        .sum();
    h / 3.0 * (f(lo) + inner + f(hi))
}

fn normal_pdf(x: f64, mean: f64, var: f64) -> f64 {
    (-(x - mean).powi(2) / (2.0 * var)).exp() / (2.0 * PI * var).sqrt()
}

fn normal_cdf(x: f64, mean: f64, var: f64) -> f64 {
    0.5 * (1.0 + libm::erf((x - mean) / (2.0 * var).sqrt()))
}

fn sup_norm_diff(x: &[f64], y: &[f64]) -> f64 {
    x.iter()
        .zip(y)
        .fold(0.0, |acc, (a, b)| acc.max((a - b).abs()))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(CASES))]

    // ---- distances ----

    #[test]
    fn pinsker_holds_for_discrete_rows((p, q) in distribution_pair()) {
        let c = pinsker(&p, &q).unwrap();
        prop_assert!(c.holds(1e-12), "{c:?}");
        prop_assert!((ipm_unit_ball(&p, &q).unwrap() - 2.0 * total_variation(&p, &q).unwrap()).abs() < 1e-14);
        prop_assert!(kl_divergence(&p, &p).unwrap().abs() < 1e-15);
    }

    #[test]
    fn pinsker_holds_for_gaussians((mp, vp, mq, vq) in scalar_pair(), (a, b) in gaussian_pair()) {
        let p = DiagGaussian::new(vec![mp], vec![vp]).unwrap();
        let q = DiagGaussian::new(vec![mq], vec![vq]).unwrap();
        let c = surrogate_pinsker(&[1.0], &[(p, q)]).unwrap();
        prop_assert!(c.holds(1e-12), "{c:?}");
        // Shared covariance in several dimensions.
        let b_shared = DiagGaussian::new(b.mean().to_vec(), a.variance().to_vec()).unwrap();
        let c = surrogate_pinsker(&[1.0], &[(a, b_shared)]).unwrap();
        prop_assert!(c.holds(1e-12), "{c:?}");
    }

    #[test]
    fn gaussian_tv_1d_matches_quadrature((mp, vp, mq, vq) in scalar_pair()) {
        let closed = gaussian_tv_1d(mp, vp, mq, vq).unwrap();
        let s = vp.sqrt().max(vq.sqrt());
        let (lo, hi) = (mp.min(mq) - 12.0 * s, mp.max(mq) + 12.0 * s);
        let numeric = 0.5 * simpson(|x| (normal_pdf(x, mp, vp) - normal_pdf(x, mq, vq)).abs(), lo, hi, 20_000);
        prop_assert!((closed - numeric).abs() < 1e-5, "closed {closed} numeric {numeric}");
    }

    #[test]
    fn w1_1d_matches_quadrature_and_is_below_w2((mp, vp, mq, vq) in scalar_pair()) {
        let w1 = w1_gaussian_1d(mp, vp, mq, vq).unwrap();
        let s = vp.sqrt().max(vq.sqrt());
        let (lo, hi) = (mp.min(mq) - 12.0 * s, mp.max(mq) + 12.0 * s);
        let numeric = simpson(|x| (normal_cdf(x, mp, vp) - normal_cdf(x, mq, vq)).abs(), lo, hi, 20_000);
        prop_assert!((w1 - numeric).abs() < 1e-5 * (1.0 + w1), "closed {w1} numeric {numeric}");
        let p = DiagGaussian::new(vec![mp], vec![vp]).unwrap();
        let q = DiagGaussian::new(vec![mq], vec![vq]).unwrap();
        prop_assert!((mp - mq).abs() <= w1 + 1e-12);
        prop_assert!(w1 <= w2_diag_gaussian(&p, &q).unwrap() + 1e-12);
    }

    #[test]
    fn talagrand_w2_bound_holds((p, q) in gaussian_pair()) {
        let c = talagrand(&p, &q).unwrap();
        prop_assert!(c.holds(1e-12), "{c:?}");
        prop_assert!(kl_diag_gaussian(&p, &q).unwrap() >= 0.0);
        prop_assert!(kl_diag_gaussian(&p, &p).unwrap().abs() < 1e-15);
    }

    #[test]
    fn talagrand_is_equality_for_equal_variances(
        mp in vec(-3.0..3.0f64, 3), mq in vec(-3.0..3.0f64, 3), var in 0.01..4.0f64,
    ) {
        let p = DiagGaussian::isotropic(mp, var).unwrap();
        let q = DiagGaussian::isotropic(mq, var).unwrap();
        let c = talagrand(&p, &q).unwrap();
        prop_assert!(c.relative_error() < 1e-12, "{c:?}");
    }

    #[test]
    fn surrogate_corrections_hold_for_weighted_pairs(
        pairs in vec(gaussian_pair(), 1..=5), raw in vec(0.0..1.0f64, 5),
    ) {
        let w = rows(&raw[..pairs.len()], pairs.len()).remove(0);
        let c = surrogate_talagrand(&w, &pairs).unwrap();
        prop_assert!(c.holds(1e-12), "{c:?}");
    }

    // ---- tabular MDPs ----

    #[test]
    fn value_solve_matches_bellman_iteration(c in case()) {
        let v = c.m.value(&c.pi).unwrap();
        let scale = 1.0 + v.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
        // Fixed point of T^π ...
        let tv = c.m.bellman_operator(&c.pi, &v).unwrap();
        prop_assert!(sup_norm_diff(&tv, &v) < 1e-11 * scale);
        // ... and the limit of iterating it from 0: the error after n steps is <= γ^n ||V||∞.
        let gamma = c.m.gamma();
        let steps = (1e-9_f64.ln() / gamma.ln()).ceil() as usize;
        let mut it = vec![0.0; c.m.n_states()];
        for _ in 0..steps {
            it = c.m.bellman_operator(&c.pi, &it).unwrap();
        }
        prop_assert!(sup_norm_diff(&it, &v) < 2e-9 * scale);
    }

    #[test]
    fn occupancy_is_a_distribution(c in case()) {
        let rho = c.m.occupancy(&c.pi, &c.rho0).unwrap();
        let mut total = 0.0;
        for s in 0..rho.nrows() {
            for a in 0..rho.ncols() {
                prop_assert!(rho[(s, a)] >= 0.0);
                total += rho[(s, a)];
            }
        }
        prop_assert!((total - 1.0).abs() < 1e-10, "sum {total}");
        // V^π(ρ0) = E_ρ[R] / (1-γ).
        let expected_r: f64 = (0..rho.nrows())
            .flat_map(|s| (0..rho.ncols()).map(move |a| (s, a)))
            .map(|(s, a)| rho[(s, a)] * c.m.reward(s, a))
            .sum();
        let v = c.m.value_at(&c.pi, &c.rho0).unwrap();
        prop_assert!((v - expected_r / (1.0 - c.m.gamma())).abs() < 1e-9 * (1.0 + v.abs()));
    }

    #[test]
    fn optimal_policy_dominates_and_is_a_fixed_point(c in case()) {
        let v_star = c.m.optimal_value().unwrap();
        let scale = 1.0 + v_star.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
        let t_star = c.m.bellman_optimality_operator(&v_star).unwrap();
        prop_assert!(sup_norm_diff(&t_star, &v_star) < 1e-10 * scale);
        for pi in [&c.pi, &c.pi_prime] {
            let v = c.m.value(pi).unwrap();
            prop_assert!(v.iter().zip(&v_star).all(|(x, y)| *x <= y + 1e-10 * scale));
        }
    }

    #[test]
    fn pdl_identity_holds(c in case()) {
        let d = performance_difference(&c.m, &c.pi, &c.pi_prime, &c.rho0).unwrap();
        prop_assert!(d.holds(1e-8), "{d:?}");
    }

    #[test]
    fn simulation_lemma_identity_holds(c in case()) {
        let d = simulation_lemma(&c.m, &c.m_hat, &c.pi, &c.rho0).unwrap();
        prop_assert!(d.holds(1e-8), "{d:?}");
    }

    #[test]
    fn bellman_ipm_lemma_holds(c in case()) {
        let radius = c.m.r_max() / (1.0 - c.m.gamma());
        let v: Vec<f64> = c.v_unit.iter().map(|x| x * radius).collect();
        let d = bellman_ipm(&c.m, &c.m_hat, &c.pi, &v).unwrap();
        prop_assert!(d.holds(1e-12), "{d:?}");
    }

    #[test]
    fn pdl_gap_as_stated_and_corrected_bound_hold(c in case()) {
        let r = regret(&c.m, &c.m_hat, &c.rho0).unwrap();
        prop_assert!(r >= -1e-9 * (1.0 + r.abs()), "regret {r}");
        let stated = pdl_gap_as_stated(&c.m, &c.m_hat, &c.rho0).unwrap();
        prop_assert!(stated.holds(1e-9), "{stated:?}");
        let corrected = corrected_regret_bound(&c.m, &c.m_hat, &c.rho0).unwrap();
        prop_assert!(corrected.holds(1e-9), "{corrected:?}");
    }

    #[test]
    fn imagined_return_bound_holds(c in case()) {
        for pi in [&c.pi, &c.pi_prime] {
            let d = imagined_return_bound(&c.m, &c.m_hat, pi, &c.rho0).unwrap();
            prop_assert!(d.holds(1e-12), "{d:?}");
        }
    }
}

// ---- regression tests for statements that are false as printed ----

/// State 0 is the start, state 1 an absorbing goal paying 1 per step. In state 0, action 0 ("risky",
/// reward 0) reaches the goal with probability `q`; action 1 ("safe") pays `r_safe` and stays.
/// The model underestimates `q` by `delta` and is exact everywhere else.
fn risky_safe_pair(gamma: f64, q: f64, delta: f64, r_safe: f64) -> (TabularMdp, TabularMdp) {
    let build = |q: f64| {
        let p = move |s: usize, a: usize, s2: usize| match (s, a) {
            (0, 0) => [1.0 - q, q][s2],
            (0, _) => [1.0, 0.0][s2],
            _ => [0.0, 1.0][s2],
        };
        let r = move |s: usize, a: usize| match (s, a) {
            (0, 0) => 0.0,
            (0, _) => r_safe,
            _ => 1.0,
        };
        TabularMdp::from_fn(2, 2, p, r, gamma).unwrap()
    };
    (build(q), build(q - delta))
}

#[test]
fn occupancy_only_reading_has_a_counterexample() {
    let (m, m_hat) = risky_safe_pair(0.99, 0.01, 0.005, 0.4);
    let rho0 = [1.0, 0.0];
    // The truth prefers the risky action, the model the safe one.
    assert_eq!(m.optimal_policy().unwrap().greedy_action(0), 0);
    assert_eq!(m_hat.optimal_policy().unwrap().greedy_action(0), 1);

    let claim = occupancy_only_claim(&m, &m_hat, &rho0).unwrap();
    // V_risky = γq / ((1-γ)(1-γ+γq)) = 49.749, V_safe = 0.4/(1-γ) = 40.
    assert!(
        (claim.lhs - (0.99 * 0.01 / (0.01 * 0.0199) - 40.0)).abs() < 1e-9,
        "{claim:?}"
    );
    assert_eq!(
        claim.rhs, 0.0,
        "π*_M̂ never visits the pair where the model is wrong"
    );
    assert!(!claim.holds(1e-9));

    // Even with both policies' occupancies, 2/(1-γ)·E[IPM] misses the regret by a factor > 9.
    let pi_star = m.optimal_policy().unwrap();
    let pi_hat = m_hat.optimal_policy().unwrap();
    let both = expected_ipm(&m, &m_hat, &m.occupancy(&pi_star, &rho0).unwrap()).unwrap()
        + expected_ipm(&m, &m_hat, &m.occupancy(&pi_hat, &rho0).unwrap()).unwrap();
    let symmetric = 2.0 / (1.0 - m.gamma()) * both;
    assert!(
        claim.lhs > 9.0 * symmetric,
        "regret {} vs {symmetric}",
        claim.lhs
    );

    // The theorem as stated and the corrected bound both hold here.
    assert!(pdl_gap_as_stated(&m, &m_hat, &rho0).unwrap().holds(0.0));
    let corrected = corrected_regret_bound(&m, &m_hat, &rho0).unwrap();
    assert!(corrected.holds(0.0), "{corrected:?}");
}

#[test]
fn occupancy_only_reading_fails_by_a_factor_growing_like_one_over_one_minus_gamma() {
    // Goal reachable on the horizon's scale (q = 1-γ), model off by δ = q/10, and the safe reward
    // halfway between the risky action's true and modelled worth, so that the model's choice flips.
    // The regret over 2/(1-γ)·(E_{ρ*}[IPM] + E_{ρ̂}[IPM]) grows like γ/(8(1-γ²)), while the
    // corrected bound stays within a factor 4(1+γ) ≈ 8 of the regret: the (1-γ)^{-2} is needed.
    let worth = |gamma: f64, q: f64| gamma * q / (1.0 - gamma + gamma * q);
    let mut last_ratio = 0.0;
    for gamma in [0.9, 0.99, 0.999] {
        let (q, delta) = (1.0 - gamma, 0.1 * (1.0 - gamma));
        let r_safe = 0.5 * (worth(gamma, q) + worth(gamma, q - delta));
        let (m, m_hat) = risky_safe_pair(gamma, q, delta, r_safe);
        let rho0 = [1.0, 0.0];
        let pi_star = m.optimal_policy().unwrap();
        let pi_hat = m_hat.optimal_policy().unwrap();
        let both = expected_ipm(&m, &m_hat, &m.occupancy(&pi_star, &rho0).unwrap()).unwrap()
            + expected_ipm(&m, &m_hat, &m.occupancy(&pi_hat, &rho0).unwrap()).unwrap();
        let r = regret(&m, &m_hat, &rho0).unwrap();
        let ratio = r / (2.0 / (1.0 - gamma) * both);
        assert!(
            ratio > 5.0 * last_ratio,
            "γ = {gamma}: ratio {ratio}, before {last_ratio}"
        );
        last_ratio = ratio;
        let corrected = corrected_regret_bound(&m, &m_hat, &rho0).unwrap();
        assert!(corrected.holds(0.0), "{corrected:?}");
        assert!(corrected.tightness() > 0.1, "γ = {gamma}: {corrected:?}");
    }
    assert!(last_ratio > 50.0, "ratio at γ = 0.999 is {last_ratio}");
}

#[test]
fn surrogate_constant_fails_for_small_sigma() {
    // σ = 0.1, |Δμ| = 0.01: 2·TV = 2·erf(0.01/(2√2·0.1)) ≈ 0.0798, sqrt(σ²/2)·sqrt(KL) = 0.005.
    let p = DiagGaussian::isotropic(vec![0.0], 0.01).unwrap();
    let q = DiagGaussian::isotropic(vec![0.01], 0.01).unwrap();
    let pairs = [(p, q)];
    let stated = surrogate_as_stated(&[1.0], &pairs).unwrap();
    assert!((stated.lhs - 2.0 * libm::erf(0.01 / (2.0 * 2f64.sqrt() * 0.1))).abs() < 1e-15);
    assert!((stated.rhs - 0.005).abs() < 1e-15);
    assert!(stated.tightness() > 15.0, "{stated:?}");
    // Pinsker and Talagrand hold on the same pair; Talagrand is tight for equal variances.
    assert!(surrogate_pinsker(&[1.0], &pairs).unwrap().holds(0.0));
    let t = surrogate_talagrand(&[1.0], &pairs).unwrap();
    assert!(t.holds(1e-15) && t.relative_error() < 1e-12, "{t:?}");
}

#[test]
fn surrogate_constant_fails_below_sigma_1_6_for_small_shifts() {
    // For |Δμ| → 0, 2·TV / (sqrt(σ²/2)·sqrt(KL)) → 4/(σ√(2π)): it exceeds 1 iff σ < 1.596.
    for (sigma, fails) in [(1.5, true), (1.7, false)] {
        let p = DiagGaussian::isotropic(vec![0.0, 0.0], sigma * sigma).unwrap();
        let q = DiagGaussian::isotropic(vec![1e-4, 0.0], sigma * sigma).unwrap();
        let c = surrogate_as_stated(&[1.0], &[(p, q)]).unwrap();
        assert_eq!(!c.holds(0.0), fails, "σ = {sigma}: {c:?}");
    }
}

#[test]
fn phase_threshold_is_1_256e_minus_6() {
    let eps = phase_threshold(0.995, 0.1).unwrap();
    assert!((eps - 1.2563e-6).abs() < 1e-10, "{eps}");
    // At the threshold the slack of eq:imagined_return_bound equals R_thresh ...
    assert!((imagined_return_slack(0.995, eps).unwrap() - 0.1).abs() < 1e-12);
    // ... while the paper's 2.5e-5 (which is just (1-γ)²) gives a slack of 1.99, not 0.1.
    assert!((imagined_return_slack(0.995, 2.5e-5).unwrap() - 1.99).abs() < 1e-9);
}

// ---- input validation ----

#[test]
fn invalid_inputs_are_errors_not_panics() {
    let ok_p = |_: usize, _: usize, s2: usize| [0.5, 0.5][s2];
    let r = |_: usize, _: usize| 0.0;
    assert!(matches!(
        TabularMdp::from_fn(2, 2, ok_p, r, 1.0),
        Err(TheoryError::InvalidDiscount(_))
    ));
    assert!(matches!(
        TabularMdp::from_fn(2, 2, |_, _, s2| [0.5, 0.6][s2], r, 0.9),
        Err(TheoryError::NotStochastic { .. })
    ));
    assert!(matches!(
        TabularMdp::from_fn(2, 2, |_, _, s2| [1.5, -0.5][s2], r, 0.9),
        Err(TheoryError::NegativeProbability { .. })
    ));
    assert!(matches!(
        TabularMdp::from_fn(2, 2, ok_p, |_, _| f64::NAN, 0.9),
        Err(TheoryError::NonFinite { .. })
    ));
    let bad_shape = Mat::<f64>::zeros(3, 2);
    assert!(matches!(
        TabularMdp::new(bad_shape.as_ref(), Mat::<f64>::zeros(2, 2).as_ref(), 0.9),
        Err(TheoryError::Shape { .. })
    ));

    let m = TabularMdp::from_fn(2, 2, ok_p, r, 0.9).unwrap();
    let wrong_policy = Policy::uniform(3, 2).unwrap();
    assert!(matches!(
        m.value(&wrong_policy),
        Err(TheoryError::Shape { .. })
    ));
    assert!(matches!(
        Policy::deterministic(2, &[0, 2]),
        Err(TheoryError::InvalidParameter { .. })
    ));
    let pi = Policy::uniform(2, 2).unwrap();
    assert!(matches!(
        m.occupancy(&pi, &[0.5, 0.6]),
        Err(TheoryError::NotStochastic { .. })
    ));
    assert!(matches!(
        bellman_ipm(&m, &m, &pi, &[1.0, 0.0]),
        Err(TheoryError::Premise { .. })
    ));
    let other = TabularMdp::from_fn(2, 2, ok_p, |_, _| 1.0, 0.9).unwrap();
    assert!(matches!(
        simulation_lemma(&m, &other, &pi, &[1.0, 0.0]),
        Err(TheoryError::ModelMismatch(_))
    ));

    assert!(DiagGaussian::new(vec![0.0], vec![0.0]).is_err());
    assert!(DiagGaussian::new(vec![0.0, 1.0], vec![1.0]).is_err());
    let a = DiagGaussian::new(vec![0.0, 0.0], vec![1.0, 2.0]).unwrap();
    let b = DiagGaussian::new(vec![0.0, 0.0], vec![2.0, 1.0]).unwrap();
    assert!(matches!(
        gaussian_tv(&a, &b),
        Err(TheoryError::Unsupported(_))
    ));
    assert!(matches!(
        surrogate_as_stated(&[1.0], &[(a.clone(), b.clone())]),
        Err(TheoryError::Premise { .. })
    ));
    assert!(surrogate_talagrand(&[0.5], &[(a, b)]).is_err());
    assert!(phase_threshold(0.0, 0.1).is_err());
    assert!(ipm_unit_ball(&[1.0], &[0.5, 0.5]).is_err());
}
