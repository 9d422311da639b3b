//! The trivial implementations pass their conformance checks, the checks catch broken ones,
//! and bad inputs are errors.

use candle_core::{DType, Device, Tensor};
use girl_traits::testing::{
    check_env, check_evaluator, check_grounder, check_prior, check_trust_region,
};
use girl_traits::*;

#[test]
fn trivial_implementations_conform() {
    check_env(|| LineEnv::new(false), 3).unwrap();
    check_env(|| LineEnv::new(true), 2).unwrap();
    let batch = ObsBatch {
        state: Some(Tensor::zeros((4, 3), DType::F32, &Device::Cpu).unwrap()),
        ..Default::default()
    };
    check_grounder(&ZeroGrounder { dim: 8 }, &batch).unwrap();
    let h = Tensor::zeros((5, 16), DType::F32, &Device::Cpu).unwrap();
    let c = Tensor::zeros((5, 8), DType::F32, &Device::Cpu).unwrap();
    check_prior(&StandardNormalPrior { dim: 4 }, &h, &c).unwrap();
    check_trust_region(&mut (), 1).unwrap();
    let eps = vec![
        Episode {
            ret: 1.0,
            length: 10,
            success: Some(true),
            task: None,
        },
        Episode {
            ret: 3.0,
            length: 10,
            success: Some(false),
            task: None,
        },
    ];
    check_evaluator(&MeanReturn, eps.as_slice()).unwrap();
    let m = MeanReturn.evaluate(&eps).unwrap();
    assert_eq!(m["mean_return"], 2.0);
    assert_eq!(m["success_rate"], 0.5);
}

/// An env that forgets its time limit: the checker must say so.
struct NoTimeLimit(LineEnv, usize);

impl Env for NoTimeLimit {
    fn id(&self) -> &str {
        "broken/no-time-limit"
    }
    fn observation_space(&self) -> &ObservationSpace {
        self.0.observation_space()
    }
    fn action_space(&self) -> &BoxSpace {
        self.0.action_space()
    }
    fn max_episode_steps(&self) -> Option<usize> {
        Some(10)
    }
    fn reset(&mut self, seed: Option<u64>) -> Result<(Observation, Info)> {
        self.1 = 0;
        self.0.reset(seed)
    }
    fn step(&mut self, action: &[f32]) -> Result<Step> {
        self.1 += 1;
        self.0.step(action)
    }
}

#[test]
fn conformance_check_catches_a_missing_time_limit() {
    let err = check_env(|| NoTimeLimit(LineEnv::new(false), 0), 1).unwrap_err();
    assert!(
        matches!(
            err,
            Error::Conformance {
                check: "env.time_limit",
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn bad_inputs_are_errors() {
    let dev = Device::Cpu;
    let m = Tensor::zeros((2, 3), DType::F64, &dev).unwrap();
    let s = Tensor::ones((2, 4), DType::F64, &dev).unwrap();
    assert!(matches!(
        DiagGaussian::new(m.clone(), s),
        Err(Error::Shape { .. })
    ));
    let g = DiagGaussian::new(m.clone(), m.ones_like().unwrap()).unwrap();
    // members must be [K, 2, 3]
    assert!(matches!(drift(&g, &g), Err(Error::Shape { .. })));
    let stacked = DiagGaussian::stack(&[g.clone(), g.clone()], 0).unwrap();
    assert!(GaussianMixture::weighted(stacked.clone(), &[0.7, 0.7]).is_err());
    assert!(GaussianMixture::weighted(stacked, &[0.5]).is_err());
    assert!(
        DiagGaussian::from_params(&Tensor::zeros((2, 5), DType::F64, &dev).unwrap(), 0.1).is_err()
    );
    let bad = DriftStats {
        drift: f64::NAN,
        eig: 0.0,
        rpl: 0.0,
        env_step: 0,
    };
    assert!(matches!(bad.validate(), Err(Error::NonFinite { .. })));
    assert!(BoxSpace::new(vec![1.0], vec![0.0]).is_err());
    let mut env = LineEnv::new(false);
    assert!(matches!(env.step(&[0.0]), Err(Error::NeedsReset { .. })));
    assert!(MeanReturn.evaluate(&[]).is_err());
    assert!(check_finite_step("e", 3, Some(&[1.0, f32::NAN]), 0.0).is_err());
    assert!(check_finite_step("e", 3, None, f64::INFINITY).is_err());
}

#[test]
fn vec_env_resets_finished_episodes_in_the_same_step() {
    let mut v = VecEnv::new(vec![LineEnv::new(false), LineEnv::new(false)]).unwrap();
    v.reset(Some(1)).unwrap();
    for t in 1..=LineEnv::HORIZON {
        let out = v.step(&[vec![0.5], vec![-0.5]]).unwrap();
        let done = t == LineEnv::HORIZON;
        assert!(out.steps.iter().all(|s| s.truncated == done));
        assert!(out.reset_obs.iter().all(|o| o.is_some() == done));
    }
    // still usable after the auto-reset
    v.step(&[vec![0.0], vec![0.0]]).unwrap();
    assert!(v.step(&[vec![0.0]]).is_err());
}

#[test]
fn rsample_has_the_right_moments() {
    let dev = Device::Cpu;
    let mean = Tensor::from_vec(vec![1.5f64; 20000], (20000, 1), &dev).unwrap();
    let std = Tensor::from_vec(vec![0.5f64; 20000], (20000, 1), &dev).unwrap();
    let g = DiagGaussian::new(mean, std).unwrap();
    let x = g
        .rsample(&mut Noise::new(0))
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f64>()
        .unwrap();
    let m = x.iter().sum::<f64>() / x.len() as f64;
    let v = x.iter().map(|a| (a - m).powi(2)).sum::<f64>() / (x.len() - 1) as f64;
    assert!(
        (m - 1.5).abs() < 0.02 && (v - 0.25).abs() < 0.02,
        "mean {m} var {v}"
    );
    // same seed, same draw
    let y = g
        .rsample(&mut Noise::new(0))
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f64>()
        .unwrap();
    assert_eq!(x, y);
}

#[test]
fn mixture_samples_follow_the_weights() {
    let dev = Device::Cpu;
    let a = DiagGaussian::new(
        Tensor::new(&[[-10.0f64]], &dev).unwrap(),
        Tensor::new(&[[0.1f64]], &dev).unwrap(),
    )
    .unwrap();
    let b = DiagGaussian::new(
        Tensor::new(&[[10.0f64]], &dev).unwrap(),
        Tensor::new(&[[0.1f64]], &dev).unwrap(),
    )
    .unwrap();
    let mix =
        GaussianMixture::weighted(DiagGaussian::stack(&[a, b], 0).unwrap(), &[0.25, 0.75]).unwrap();
    let x = mix
        .sample(8000, &mut Noise::new(1))
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f64>()
        .unwrap();
    let right = x.iter().filter(|v| **v > 0.0).count() as f64 / x.len() as f64;
    assert!((right - 0.75).abs() < 0.02, "{right}");
    // far-apart members: entropy ≈ mean member entropy + H(weights), and the bounds agree
    let hw = -(0.25f64 * 0.25f64.ln() + 0.75 * 0.75f64.ln());
    let mean_h = mix.mean_member_entropy().unwrap().to_vec1::<f64>().unwrap()[0];
    for h in [
        mix.entropy_lower_bound().unwrap(),
        mix.entropy_upper_bound().unwrap(),
    ] {
        let h = h.to_vec1::<f64>().unwrap()[0];
        assert!((h - (mean_h + hw)).abs() < 1e-6, "{h} vs {}", mean_h + hw);
    }
}
