//! Properties of the trust regions: clip ranges, the direction of the dual updates, the warm
//! start, per-task independence, serde state and rejection of non-finite statistics.

use candle_core::{Device, Tensor};
use girl_traits::testing::check_trust_region;
use girl_traits::{DiagGaussian, DriftStats, Error, Noise, TrustRegion};
use girl_trust::{
    AdaptiveConfig, AdaptiveTrustRegion, ControllerConfig, FixedBeta, PerTask, Phase, Region, Rule,
    SignalConfig, TrustRegionConfig, WarmStart,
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
                rule: Rule::Literal,
            })
        })
}

fn controller() -> impl Strategy<Value = ControllerConfig> {
    (0.0f64..2.0, 0.001f64..1.0, 0.0f64..3.0, 0.0f64..0.5).prop_map(|(floor, ema, gain, eta)| {
        ControllerConfig {
            drift_floor: floor,
            ema,
            gain,
            eta_log_beta: eta,
        }
    })
}

/// The controller with the default parameters after a warm start over `warm` updates of
/// constant signals (Δ = 1.5 with the floor at 1, EIG 0.03, RPL 1.5): δ0 = 0.5.
fn warmed_controller(warm: u64) -> AdaptiveTrustRegion {
    let cfg = AdaptiveConfig {
        warm_start: Some(WarmStart {
            env_steps: warm,
            min_updates: 1,
        }),
        ..AdaptiveConfig::controlled()
    };
    let mut tr = AdaptiveTrustRegion::new(cfg).unwrap();
    for step in 0..=warm {
        tr.update(0, &signal(1.5, 0.03, 1.5, step)).unwrap();
    }
    assert_eq!(tr.phase(), Phase::Active);
    assert!((tr.delta(0).unwrap().unwrap() - 0.5).abs() < 1e-12);
    tr
}

fn signal(drift: f64, eig: f64, rpl: f64, env_step: u64) -> DriftStats {
    DriftStats {
        drift,
        eig,
        rpl,
        env_step,
    }
}

/// Injected drift: β rises while Δ sits above the floor + δ, and falls back once Δ drops,
/// in both directions within a few hundred updates, never reaching a clip.
#[test]
fn controller_beta_responds_to_injected_drift() {
    let mut tr = warmed_controller(100);
    let b0 = tr.beta(0).unwrap();
    let mut step = 101;
    let mut run = |tr: &mut AdaptiveTrustRegion, drift: f64, n: usize| {
        let mut betas = Vec::new();
        for _ in 0..n {
            tr.update(0, &signal(drift, 0.03, 1.5, step)).unwrap();
            step += 1;
            betas.push(tr.beta(0).unwrap());
        }
        betas
    };
    // Δ at floor + δ: β holds
    let steady = run(&mut tr, 1.5, 50);
    assert!(steady.iter().all(|&b| (b - b0).abs() < 1e-9), "{steady:?}");
    // drift injected: Δ = 3 (excess 2 = 4δ)
    let up = run(&mut tr, 3.0, 150);
    assert!(up.windows(2).all(|w| w[1] > w[0]), "β rises monotonically");
    let peak = *up.last().unwrap();
    assert!(peak > 4.0 * b0, "β {b0} → {peak}");
    assert!(peak < AdaptiveConfig::paper().beta_max);
    // drift gone: Δ under the floor
    let down = run(&mut tr, 0.8, 150);
    assert!(
        down.windows(2).all(|w| w[1] < w[0]),
        "β falls monotonically"
    );
    assert!(
        *down.last().unwrap() < b0,
        "β {peak} → {}",
        down.last().unwrap()
    );
    // the literal rule on the same stream only rises
    let mut lit = AdaptiveTrustRegion::new(AdaptiveConfig {
        warm_start: Some(WarmStart {
            env_steps: 100,
            min_updates: 1,
        }),
        ..AdaptiveConfig::paper()
    })
    .unwrap();
    for step in 0..=500u64 {
        lit.update(0, &signal(1.5, 0.03, 1.5, step)).unwrap();
    }
    assert!(lit.beta(0).unwrap() > 1.0 && lit.delta(0).unwrap().unwrap() < 1.5);
}

/// δ follows the signals' relative changes in both directions: EIG up widens it, RPL up
/// narrows it, each by its τ power; back to the warm-start levels, δ returns to δ0.
#[test]
fn controller_delta_moves_both_ways() {
    let mut tr = warmed_controller(100);
    let d0 = tr.delta(0).unwrap().unwrap();
    let mut step = 101;
    let mut feed = |tr: &mut AdaptiveTrustRegion, eig: f64, rpl: f64| {
        for _ in 0..2000 {
            tr.update(0, &signal(1.5, eig, rpl, step)).unwrap();
            step += 1;
        }
        tr.delta(0).unwrap().unwrap()
    };
    let wide = feed(&mut tr, 0.12, 1.5); // EIG ×4: δ ×4^0.5
    assert!((wide / d0 - 2.0).abs() < 1e-3, "δ {d0} → {wide}");
    let back = feed(&mut tr, 0.03, 1.5);
    assert!((back / d0 - 1.0).abs() < 1e-3, "δ {wide} → {back}");
    let narrow = feed(&mut tr, 0.03, 3.0); // RPL ×2: δ ×2^−1.5
    assert!(
        (narrow / d0 - 2f64.powf(-1.5)).abs() < 1e-3,
        "δ {d0} → {narrow}"
    );
    // EIG of exactly 0 (identical members) stays finite
    feed(&mut tr, 0.0, 3.0);
    assert!(tr.validate().is_ok());
}

/// A config without `rule` (every run before the controller) reads as the literal rule.
#[test]
fn configs_without_a_rule_are_literal() {
    let mut v = serde_json::to_value(AdaptiveConfig::paper()).unwrap();
    v.as_object_mut().unwrap().remove("rule");
    let back: AdaptiveConfig = serde_json::from_value(v).unwrap();
    assert_eq!(back.rule, Rule::Literal);
    let tagged: TrustRegionConfig = serde_json::from_str(
        r#"{"kind": "adaptive", "rule": {"kind": "controller", "gain": 2.0}}"#,
    )
    .unwrap();
    let TrustRegionConfig::Adaptive(c) = tagged else {
        panic!("adaptive")
    };
    assert_eq!(
        c.rule,
        Rule::Controller(ControllerConfig {
            gain: 2.0,
            ..ControllerConfig::default()
        })
    );
    for bad in [
        r#"{"kind": "adaptive", "rule": {"kind": "controller", "ema": 0.0}}"#,
        r#"{"kind": "adaptive", "rule": {"kind": "controller", "gain": -1.0}}"#,
    ] {
        let cfg: TrustRegionConfig = serde_json::from_str(bad).unwrap();
        assert!(matches!(cfg.build(), Err(Error::Invalid { .. })), "{bad}");
    }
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
    fn the_controller_stays_in_its_clip_ranges(cfg in config(), k in controller(), warm in 1u64..20, seq in prop::collection::vec(stats(), 1..200)) {
        let cfg = AdaptiveConfig { rule: Rule::Controller(k), warm_start: Some(WarmStart { env_steps: warm, min_updates: 1 }), ..cfg };
        let mut tr = AdaptiveTrustRegion::new(cfg.clone()).unwrap();
        for (i, s) in seq.iter().enumerate() {
            tr.update(0, &DriftStats { env_step: i as u64, ..*s }).unwrap();
            let (b, d) = (tr.beta(0).unwrap(), tr.delta(0).unwrap().unwrap());
            prop_assert!(b >= cfg.beta_min && b <= cfg.beta_max, "β = {b}");
            prop_assert!(d >= cfg.delta_min && d <= cfg.delta_max, "δ = {d}");
        }
        // a saved state passes the restore check
        let back: AdaptiveTrustRegion = serde_json::from_str(&serde_json::to_string(&tr).unwrap()).unwrap();
        prop_assert!(back.validate().is_ok());
        prop_assert_eq!(back, tr);
    }

    #[test]
    fn controller_beta_steps_on_the_relative_error_above_the_floor(cfg in config(), k in controller(), s in stats()) {
        let cfg = AdaptiveConfig { rule: Rule::Controller(k), ..cfg };
        let mut tr = AdaptiveTrustRegion::new(cfg.clone()).unwrap();
        let (b0, d0) = (tr.beta(0).unwrap(), tr.delta(0).unwrap().unwrap());
        tr.update(0, &s).unwrap();
        let excess = (s.drift - k.drift_floor).max(0.0);
        let error = ((excess - d0) / d0).clamp(-1.0, 1.0);
        let expect = (b0 * (k.eta_log_beta * error).exp()).clamp(cfg.beta_min, cfg.beta_max);
        let b1 = tr.beta(0).unwrap();
        prop_assert!((b1 - expect).abs() <= 1e-12 * expect, "β {b0} → {b1}, expected {expect}");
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
    for cfg in [
        TrustRegionConfig::default(),
        TrustRegionConfig::Adaptive(AdaptiveConfig::paper()),
    ] {
        resumes_exactly(cfg);
    }
}

fn resumes_exactly(cfg: TrustRegionConfig) {
    let seq: Vec<DriftStats> = (0..300)
        .map(|i| DriftStats {
            drift: (i % 7) as f64 * 0.3,
            eig: (i % 3) as f64 * 0.2,
            rpl: (i % 5) as f64 * 0.1,
            env_step: 50_000 + 100 * i,
        })
        .collect();
    let mut a = PerTask::replicate(cfg.build().unwrap(), 2).unwrap();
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
    let mut b = PerTask::replicate(cfg.build().unwrap(), 2).unwrap();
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

/// A region saved before the controller existed (no `rule`, no log sums while warming up, no
/// anchor) loads as the literal rule in the same state and continues as before.
#[test]
fn regions_saved_before_the_controller_load() {
    let mut tr = AdaptiveTrustRegion::new(AdaptiveConfig::paper()).unwrap();
    tr.update(0, &signal(2.0, 0.03, 1.9, 100)).unwrap();
    let mut v = serde_json::to_value(&tr).unwrap();
    let o = v.as_object_mut().unwrap();
    o.remove("anchor");
    o["config"].as_object_mut().unwrap().remove("rule");
    let phase = o["phase"].as_object_mut().unwrap();
    phase.remove("log_eig_sum");
    phase.remove("log_rpl_sum");
    let old: AdaptiveTrustRegion = serde_json::from_value(v).unwrap();
    assert_eq!(old.config().rule, Rule::Literal);
    assert_eq!(
        (old.beta(0).unwrap(), old.delta(0).unwrap()),
        (tr.beta(0).unwrap(), tr.delta(0).unwrap())
    );
    assert!(old.validate().is_ok());
}
