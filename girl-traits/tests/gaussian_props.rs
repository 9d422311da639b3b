//! Property tests of the Gaussian, mixture, drift, EIG and RPL math on random Gaussians.
//!
//! Monte Carlo comparisons use seeded noise and allow `MC_SIGMAS` standard errors.

use candle_core::{Device, Tensor};
use girl_traits::{
    drift, eig, rpl, rpl_mc, DiagGaussian, EigEstimator, GaussianMixture, Noise, RplEstimator,
};
use proptest::prelude::*;

const MC_SIGMAS: f64 = 6.0;

fn gaussian(mean: &[f64], std: &[f64]) -> DiagGaussian {
    let d = mean.len();
    DiagGaussian::new(
        Tensor::from_vec(mean.to_vec(), (1, d), &Device::Cpu).unwrap(),
        Tensor::from_vec(std.to_vec(), (1, d), &Device::Cpu).unwrap(),
    )
    .unwrap()
}

/// K members stacked `[K, 1, d]`.
fn members(params: &[Params]) -> DiagGaussian {
    let gs: Vec<DiagGaussian> = params.iter().map(|(m, s)| gaussian(m, s)).collect();
    DiagGaussian::stack(&gs, 0).unwrap()
}

fn scalar(t: &Tensor) -> f64 {
    t.flatten_all().unwrap().to_vec1::<f64>().unwrap()[0]
}

/// A Gaussian's (mean, std) parameters.
type Params = (Vec<f64>, Vec<f64>);

fn params(d: usize) -> impl Strategy<Value = Params> {
    (
        prop::collection::vec(-3.0f64..3.0, d),
        prop::collection::vec(0.3f64..2.5, d),
    )
}

fn pair() -> impl Strategy<Value = (Params, Params)> {
    (1usize..=4).prop_flat_map(|d| (params(d), params(d)))
}

fn ensemble() -> impl Strategy<Value = Vec<Params>> {
    (1usize..=5, 1usize..=3).prop_flat_map(|(k, d)| prop::collection::vec(params(d), k))
}

/// MC estimate of `KL(p ‖ q)` and its standard error.
fn kl_mc(p: &DiagGaussian, q: &DiagGaussian, samples: usize, seed: u64) -> (f64, f64) {
    let mix = GaussianMixture::uniform(q.unsqueeze(0).unwrap()).unwrap();
    let est = rpl_mc(p, &mix, samples, &mut Noise::new(seed)).unwrap();
    (scalar(&est.mean), scalar(&est.std_err))
}

proptest! {
    #![proptest_config(ProptestConfig { failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn kl_is_nonnegative_and_zero_on_itself(((m1, s1), (m2, s2)) in pair()) {
        let p = gaussian(&m1, &s1);
        let q = gaussian(&m2, &s2);
        prop_assert!(scalar(&p.kl(&q).unwrap()) >= -1e-12);
        prop_assert!(scalar(&p.kl(&p).unwrap()).abs() < 1e-12);
    }

    #[test]
    fn analytic_kl_agrees_with_monte_carlo(((m1, s1), (m2, s2)) in pair()) {
        let p = gaussian(&m1, &s1);
        let q = gaussian(&m2, &s2);
        let exact = scalar(&p.kl(&q).unwrap());
        let (mc, se) = kl_mc(&p, &q, 4000, 11);
        prop_assert!((exact - mc).abs() <= MC_SIGMAS * se + 1e-9, "exact {exact} mc {mc} ± {se}");
    }

    #[test]
    fn kl_of_factorised_gaussians_adds_over_dimensions(
        ((m1, s1), (m2, s2)) in (2usize..=6).prop_flat_map(|d| (params(d), params(d))),
        split in 1usize..6,
    ) {
        let d = m1.len();
        let split = split.min(d - 1).max(1);
        let p = gaussian(&m1, &s1);
        let q = gaussian(&m2, &s2);
        let whole = scalar(&p.kl(&q).unwrap());
        let a = scalar(&p.narrow(1, 0, split).unwrap().kl(&q.narrow(1, 0, split).unwrap()).unwrap());
        let b = scalar(&p.narrow(1, split, d - split).unwrap().kl(&q.narrow(1, split, d - split).unwrap()).unwrap());
        prop_assert!((whole - (a + b)).abs() <= 1e-10 * (1.0 + whole.abs()));
    }

    #[test]
    fn entropy_agrees_with_monte_carlo((m, s) in (1usize..=4).prop_flat_map(params)) {
        let p = gaussian(&m, &s);
        let exact = scalar(&p.entropy().unwrap());
        let mix = GaussianMixture::uniform(p.unsqueeze(0).unwrap()).unwrap();
        let est = mix.entropy_mc(4000, &mut Noise::new(5)).unwrap();
        let (mc, se) = (scalar(&est.mean), scalar(&est.std_err));
        prop_assert!((exact - mc).abs() <= MC_SIGMAS * se + 1e-9);
    }

    #[test]
    fn mixture_entropy_bounds_sandwich_monte_carlo(ps in ensemble()) {
        let mix = GaussianMixture::uniform(members(&ps)).unwrap();
        let lo = scalar(&mix.entropy_lower_bound().unwrap());
        let hi = scalar(&mix.entropy_upper_bound().unwrap());
        let est = mix.entropy_mc(8000, &mut Noise::new(3)).unwrap();
        let (mc, se) = (scalar(&est.mean), scalar(&est.std_err));
        prop_assert!(lo <= hi + 1e-12, "lower {lo} > upper {hi}");
        prop_assert!(lo <= mc + MC_SIGMAS * se, "lower {lo} > mc {mc} ± {se}");
        prop_assert!(mc - MC_SIGMAS * se <= hi, "mc {mc} ± {se} > upper {hi}");
        // and the generic bounds: concavity below, mean entropy + H(weights) above
        let mean_h = scalar(&mix.mean_member_entropy().unwrap());
        let k = ps.len() as f64;
        prop_assert!(mean_h <= lo + 1e-12 && hi <= mean_h + k.ln() + 1e-12);
    }

    #[test]
    fn eig_is_nonnegative_and_bounded_by_ln_k(ps in ensemble()) {
        let m = members(&ps);
        let mut noise = Noise::new(9);
        let lo = scalar(&eig(&m, EigEstimator::Bhattacharyya, &mut noise).unwrap());
        let hi = scalar(&eig(&m, EigEstimator::PairwiseKl, &mut noise).unwrap());
        prop_assert!(lo >= -1e-12 && lo <= hi + 1e-12 && hi <= (ps.len() as f64).ln() + 1e-12, "lower {lo} upper {hi} K {}", ps.len());
        let mix = GaussianMixture::uniform(m.clone()).unwrap();
        let est = mix.entropy_mc(8000, &mut noise).unwrap();
        let mc_eig = scalar(&est.mean) - scalar(&mix.mean_member_entropy().unwrap());
        prop_assert!(mc_eig >= -MC_SIGMAS * scalar(&est.std_err));
    }

    #[test]
    fn eig_is_zero_for_identical_members((m, s) in (1usize..=3).prop_flat_map(params), k in 1usize..=5) {
        let ms = members(&vec![(m, s); k]);
        let mut noise = Noise::new(4);
        prop_assert!(scalar(&eig(&ms, EigEstimator::Bhattacharyya, &mut noise).unwrap()).abs() < 1e-12);
        prop_assert!(scalar(&eig(&ms, EigEstimator::PairwiseKl, &mut noise).unwrap()).abs() < 1e-12);
        let mix = GaussianMixture::uniform(ms).unwrap();
        let est = mix.entropy_mc(4000, &mut noise).unwrap();
        let mc_eig = scalar(&est.mean) - scalar(&mix.mean_member_entropy().unwrap());
        prop_assert!(mc_eig.abs() <= MC_SIGMAS * scalar(&est.std_err) + 1e-12);
    }

    #[test]
    fn rpl_is_nonnegative_bounded_by_drift_and_matches_monte_carlo(
        (q, ps) in (1usize..=5, 1usize..=3).prop_flat_map(|(k, d)| (params(d), prop::collection::vec(params(d), k)))
    ) {
        let post = gaussian(&q.0, &q.1);
        let m = members(&ps);
        let mut noise = Noise::new(2);
        let upper = scalar(&rpl(&post, &m, RplEstimator::Variational, &mut noise).unwrap());
        let dr = scalar(&drift(&post, &m).unwrap());
        prop_assert!(upper >= -1e-12, "RPL {upper} < 0");
        prop_assert!(upper <= dr + 1e-10, "variational RPL {upper} above the mean member KL {dr}");
        let mix = GaussianMixture::uniform(m).unwrap();
        let est = rpl_mc(&post, &mix, 8000, &mut noise).unwrap();
        let (mc, se) = (scalar(&est.mean), scalar(&est.std_err));
        prop_assert!(mc >= -MC_SIGMAS * se && mc <= upper + MC_SIGMAS * se, "mc {mc} ± {se}, upper {upper}");
        if ps.len() == 1 {
            prop_assert!((upper - dr).abs() <= 1e-10 * (1.0 + dr), "K = 1: RPL must equal KL");
        }
    }

    #[test]
    fn drift_is_zero_when_every_member_is_the_posterior((m, s) in (1usize..=3).prop_flat_map(params), k in 1usize..=5) {
        let post = gaussian(&m, &s);
        let ms = members(&vec![(m, s); k]);
        prop_assert!(scalar(&drift(&post, &ms).unwrap()).abs() < 1e-12);
    }
}
