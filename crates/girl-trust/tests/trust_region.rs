//! Properties of the trust regions: clip ranges, the direction of the dual updates, the warm
//! start, per-task independence, serde state and rejection of non-finite statistics.

use candle_core::{Device, Tensor};
use girl_traits::testing::check_trust_region;
use girl_traits::{DiagGaussian, DriftStats, Error, Noise, TrustRegion};
use girl_trust::{
    AdaptiveConfig, AdaptiveTrustRegion, FixedBeta, PerTask, Phase, Region, SignalConfig,
    TrustRegionConfig, WarmStart,
};
use proptest::prelude::*;

fn no_warm() -> AdaptiveConfig {
    AdaptiveConfig {
        warm_start: None,
        ..AdaptiveConfig::paper()
    }
}

fn stats() -> impl Strategy<Value = DriftStats> {
    (0.0f64..20.0, 0.0f64..5.0, 0.0f64..5.0).prop_map(|(drift, eig, rpl)| DriftStats {
        drift,
        eig,
        rpl,
        env_step: 0,
    })
}

/// Valid configs with wide step sizes so that the clip ranges are actually reached.
fn config() -> impl Strategy<Value = AdaptiveConfig> {
    (
        0.001f64..1.0,
        1.0f64..20.0,
        0.001f64..1.0,
        1.0f64..5.0,
        0.0f64..1.0,
        0.0f64..1.0,
        0.0f64..1.0,
        0.0f64..1.0,
    )
        .prop_flat_map(|(bmin, bmax, dmin, dmax, ed, eb, ri, di)| {
            (0.0f64..3.0, 0.0f64..3.0).prop_map(move |(te, tr)| AdaptiveConfig {
                beta_min: bmin,
                beta_max: bmax,
                beta_init: bmin + ri * (bmax - bmin),
                delta_min: dmin,
                delta_max: dmax,
                delta_init: dmin + di * (dmax - dmin),
                eta_delta: ed,
                eta_beta: eb,
                tau_eig: te,
                tau_rpl: tr,
                warm_start: None,
            })
        })
}

proptest! {
    #![proptest_config(ProptestConfig { failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn delta_and_beta_stay_in_their_clip_ranges(cfg in config(), seq in prop::collection::vec(stats(), 1..200)) {
        let mut tr = AdaptiveTrustRegion::new(cfg.clone()).unwrap();
        for s in &seq {
            tr.update(0, s).unwrap();
            let (b, d) = (tr.beta(0).unwrap(), tr.delta(0).unwrap().unwrap());
            prop_assert!(b >= cfg.beta_min && b <= cfg.beta_max, "β = {b}");
            prop_assert!(d >= cfg.delta_min && d <= cfg.delta_max, "δ = {d}");
        }
    }

    #[test]
    fn beta_rises_while_drift_exceeds_delta_and_falls_below(cfg in config(), s in stats()) {
        let mut tr = AdaptiveTrustRegion::new(cfg.clone()).unwrap();
        let (b0, d0) = (tr.beta(0).unwrap(), tr.delta(0).unwrap().unwrap());
        tr.update(0, &s).unwrap();
        let b1 = tr.beta(0).unwrap();
        let step = cfg.eta_beta * (s.drift - d0);
        let expect = (b0 + step).clamp(cfg.beta_min, cfg.beta_max);
        prop_assert!((b1 - expect).abs() <= 1e-12, "β {b0} → {b1}, expected {expect}");
        if s.drift > d0 && b0 < cfg.beta_max && cfg.eta_beta > 0.0 { prop_assert!(b1 > b0); }
        if s.drift < d0 && b0 > cfg.beta_min && cfg.eta_beta > 0.0 { prop_assert!(b1 < b0); }
    }

    #[test]
    fn delta_follows_eig_minus_rpl(cfg in config(), s in stats()) {
        let mut tr = AdaptiveTrustRegion::new(cfg.clone()).unwrap();
        let d0 = tr.delta(0).unwrap().unwrap();
        tr.update(0, &s).unwrap();
        let d1 = tr.delta(0).unwrap().unwrap();
        let expect = (d0 + cfg.eta_delta * (cfg.tau_eig * s.eig - cfg.tau_rpl * s.rpl)).clamp(cfg.delta_min, cfg.delta_max);
        prop_assert!((d1 - expect).abs() <= 1e-12);
    }

    #[test]
    fn non_finite_statistics_are_rejected_and_change_nothing(cfg in config(), s in stats(), which in 0usize..3, bad in prop::sample::select(vec![f64::NAN, f64::INFINITY, f64::NEG_INFINITY])) {
        let mut tr = AdaptiveTrustRegion::new(cfg).unwrap();
        tr.update(0, &s).unwrap();
        let before = tr.clone();
        let mut b = s;
        match which { 0 => b.drift = bad, 1 => b.eig = bad, _ => b.rpl = bad }
        let rejected = matches!(tr.update(0, &b), Err(Error::NonFinite { .. }));
        prop_assert!(rejected);
        prop_assert_eq!(tr, before);
    }

    #[test]
    fn warm_start_sets_delta0_to_the_mean_drift(drifts in prop::collection::vec(0.0f64..3.0, 1..40), every in 100u64..2000) {
        let ws = WarmStart { env_steps: 10_000, min_updates: 1 };
        let cfg = AdaptiveConfig { warm_start: Some(ws), ..AdaptiveConfig::paper() };
        let mut tr = AdaptiveTrustRegion::new(cfg.clone()).unwrap();
        let start = 50_000u64; // updates start after prefill
        let mut seen = Vec::new();
        let mut step = start;
        loop {
            let d = drifts[seen.len() % drifts.len()];
            tr.update(0, &DriftStats { drift: d, eig: 1.0, rpl: 0.0, env_step: step }).unwrap();
            seen.push(d);
            if step - start >= ws.env_steps {
                break;
            }
            let warming = matches!(tr.phase(), Phase::WarmingUp { .. });
            prop_assert!(warming);
            prop_assert_eq!(tr.beta(0).unwrap(), cfg.beta_init);
            step += every;
        }
        prop_assert_eq!(tr.phase(), Phase::Active);
        let mean = seen.iter().sum::<f64>() / seen.len() as f64;
        let want = mean.clamp(cfg.delta_min, cfg.delta_max);
        prop_assert!((tr.delta(0).unwrap().unwrap() - want).abs() < 1e-12);
    }
}

#[test]
fn regions_conform() {
    check_trust_region(&mut AdaptiveTrustRegion::new(no_warm()).unwrap(), 1).unwrap();
    check_trust_region(
        &mut AdaptiveTrustRegion::new(AdaptiveConfig::paper()).unwrap(),
        1,
    )
    .unwrap();
    check_trust_region(&mut FixedBeta::new(0.5).unwrap(), 1).unwrap();
    let mut per = PerTask::replicate(TrustRegionConfig::default().build().unwrap(), 10).unwrap();
    check_trust_region(&mut per, 10).unwrap();
}

#[test]
fn fixed_beta_never_moves() {
    let mut f = FixedBeta::new(2.0).unwrap();
    for d in [0.0, 1.0, 100.0] {
        f.update(
            0,
            &DriftStats {
                drift: d,
                eig: 3.0,
                rpl: 0.0,
                env_step: 0,
            },
        )
        .unwrap();
        assert_eq!(f.beta(0).unwrap(), 2.0);
    }
    assert!(FixedBeta::new(0.0).is_err() && FixedBeta::new(f64::NAN).is_err());
}

#[test]
fn per_task_regions_are_independent() {
    let mut per = PerTask::replicate(AdaptiveTrustRegion::new(no_warm()).unwrap(), 3).unwrap();
    for _ in 0..100 {
        per.update(
            1,
            &DriftStats {
                drift: 5.0,
                eig: 2.0,
                rpl: 0.0,
                env_step: 0,
            },
        )
        .unwrap();
    }
    assert!(per.beta(1).unwrap() > per.beta(0).unwrap());
    assert!(per.delta(1).unwrap() > per.delta(2).unwrap());
    assert_eq!(per.beta(0).unwrap(), per.beta(2).unwrap());
    assert!(matches!(
        per.beta(3),
        Err(Error::TaskOutOfRange { task: 3, tasks: 3 })
    ));
    let s = DriftStats {
        drift: 1.0,
        eig: 0.0,
        rpl: 0.0,
        env_step: 0,
    };
    assert!(matches!(
        per.update(7, &s),
        Err(Error::TaskOutOfRange { .. })
    ));
}

#[test]
fn serialised_state_resumes_exactly() {
    let seq: Vec<DriftStats> = (0..300)
        .map(|i| DriftStats {
            drift: (i % 7) as f64 * 0.3,
            eig: (i % 3) as f64 * 0.2,
            rpl: (i % 5) as f64 * 0.1,
            env_step: 50_000 + 100 * i,
        })
        .collect();
    let mut a = PerTask::replicate(TrustRegionConfig::default().build().unwrap(), 2).unwrap();
    for s in &seq {
        a.update(0, s).unwrap();
        a.update(
            1,
            &DriftStats {
                drift: s.drift * 2.0,
                ..*s
            },
        )
        .unwrap();
    }
    let mut b = PerTask::replicate(TrustRegionConfig::default().build().unwrap(), 2).unwrap();
    for s in &seq[..150] {
        b.update(0, s).unwrap();
        b.update(
            1,
            &DriftStats {
                drift: s.drift * 2.0,
                ..*s
            },
        )
        .unwrap();
    }
    let json = serde_json::to_string(&b).unwrap();
    let mut b: PerTask<Region> = serde_json::from_str(&json).unwrap();
    for s in &seq[150..] {
        b.update(0, s).unwrap();
        b.update(
            1,
            &DriftStats {
                drift: s.drift * 2.0,
                ..*s
            },
        )
        .unwrap();
    }
    assert_eq!(a, b);
    for t in 0..2 {
        assert_eq!(a.beta(t).unwrap().to_bits(), b.beta(t).unwrap().to_bits());
    }
}

#[test]
fn bad_configs_are_rejected() {
    let bad = [
        AdaptiveConfig {
            beta_min: 0.0,
            ..no_warm()
        },
        AdaptiveConfig {
            beta_min: 5.0,
            beta_max: 1.0,
            ..no_warm()
        },
        AdaptiveConfig {
            delta_init: 3.0,
            ..no_warm()
        },
        AdaptiveConfig {
            eta_beta: f64::NAN,
            ..no_warm()
        },
        AdaptiveConfig {
            tau_rpl: -1.0,
            ..no_warm()
        },
        AdaptiveConfig {
            warm_start: Some(WarmStart {
                env_steps: 10,
                min_updates: 0,
            }),
            ..no_warm()
        },
    ];
    for cfg in bad {
        assert!(
            matches!(
                AdaptiveTrustRegion::new(cfg.clone()),
                Err(Error::Invalid { .. } | Error::NonFinite { .. })
            ),
            "{cfg:?}"
        );
    }
    assert!(
        serde_json::from_str::<TrustRegionConfig>(r#"{"kind": "adaptive", "beta_mni": 0.1}"#)
            .is_err()
    );
    let cfg: TrustRegionConfig = serde_json::from_str(r#"{"kind": "fixed", "beta": 1.0}"#).unwrap();
    assert!(matches!(cfg.build().unwrap(), Region::Fixed(_)));
    assert!(
        serde_json::from_str::<TrustRegionConfig>(r#"{"kind": "fixed", "beta": -1.0}"#)
            .unwrap()
            .build()
            .is_err()
    );
}

#[test]
fn signals_group_by_task() {
    let dev = Device::Cpu;
    let q = DiagGaussian::new(
        Tensor::new(&[[0.0f64], [1.0], [2.0], [3.0]], &dev).unwrap(),
        Tensor::ones((4, 1), candle_core::DType::F64, &dev).unwrap(),
    )
    .unwrap();
    let p0 = DiagGaussian::new(
        Tensor::zeros((4, 1), candle_core::DType::F64, &dev).unwrap(),
        Tensor::ones((4, 1), candle_core::DType::F64, &dev).unwrap(),
    )
    .unwrap();
    let members = DiagGaussian::stack(&[p0.clone(), p0], 0).unwrap();
    let sig = SignalConfig::default()
        .signals(&q, &members, &mut Noise::new(0))
        .unwrap();
    // KL(N(m,1) ‖ N(0,1)) = m²/2: 0, 0.5, 2, 4.5
    let per = sig.stats_per_task(&[0, 1, 0, 1], 3, 7).unwrap();
    assert!((per[0].unwrap().drift - 1.0).abs() < 1e-12);
    assert!((per[1].unwrap().drift - 2.5).abs() < 1e-12);
    assert!(per[2].is_none());
    let all = sig.stats(7).unwrap();
    assert!(
        (all.drift - 1.75).abs() < 1e-12 && all.eig.abs() < 1e-12 && (all.rpl - 1.75).abs() < 1e-12
    );
    assert!(sig.stats_per_task(&[0, 1, 0], 3, 7).is_err());
    assert!(sig.stats_per_task(&[0, 1, 0, 5], 3, 7).is_err());
}
