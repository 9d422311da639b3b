//! Shapes for state, pixel and mixed observations; wrong-shaped inputs are errors.

mod common;

use candle_core::{DType, Device, Tensor};
use common::{synthetic, tiny};
use girl_rssm::{ObsConfig, Rssm};
use girl_traits::Noise;

#[test]
fn shapes_for_state_pixel_and_mixed_observations() {
    for obs in [
        ObsConfig::state(3),
        ObsConfig::pixels(16),
        ObsConfig::mixed(3, 8),
    ] {
        let cfg = tiny(obs).with_tasks(2);
        let model = Rssm::new(cfg.clone(), &Device::Cpu, 0).unwrap();
        let (b, t) = (3, 5);
        let batch = synthetic(&cfg, b, t, 1, None);
        let mut noise = Noise::new(2);
        let post = model
            .observe(&batch.obs, &batch.actions, &batch.is_first, &mut noise)
            .unwrap();
        assert_eq!(post.h.dims(), [b, t, cfg.deter]);
        assert_eq!(post.z.dims(), [b, t, cfg.stoch]);
        assert_eq!(post.dist.mean().dims(), [b, t, cfg.stoch]);
        assert_eq!(
            model.embed(&batch.obs).unwrap().dims(),
            [b * t, cfg.embed_dim()]
        );

        let loss = model.loss(&batch, &(), 0, &mut noise).unwrap();
        let m = loss.metrics(cfg.loss.consistency).unwrap();
        assert!(
            m.total.is_finite() && m.drift >= 0.0 && m.eig >= 0.0 && m.rpl >= 0.0,
            "{m:?}"
        );
        assert_eq!(loss.signals.drift.dims(), [b, t]);
        assert_eq!(loss.per_task.as_ref().unwrap().len(), 2);

        let start = post.flat_states().unwrap();
        let tasks: Vec<usize> = (0..b * t).map(|i| i % 2).collect();
        let a_dim = cfg.action_dim;
        let im = model
            .imagine(
                &start,
                Some(&tasks),
                4,
                |f| Ok(f.narrow(1, 0, a_dim)?.tanh()?),
                &mut noise,
            )
            .unwrap();
        // time-major: [H(+1), N, ...]
        assert_eq!(im.h.dims(), [5, b * t, cfg.deter]);
        assert_eq!(im.z.dims(), [5, b * t, cfg.stoch]);
        assert_eq!(im.actions.dims(), [4, b * t, a_dim]);
        assert_eq!(im.c_hat.dims(), [4, b * t, cfg.d_g]);
        assert_eq!(
            im.members.mean().dims(),
            [cfg.ensemble, 4, b * t, cfg.stoch]
        );
        assert_eq!(im.feat().unwrap().dims(), [5, b * t, cfg.feat_dim()]);

        let feat = start.feat().unwrap();
        assert_eq!(model.reward(&feat).unwrap().dims(), [b * t]);
        assert_eq!(model.continue_prob(&feat).unwrap().dims(), [b * t]);
        if let Some(p) = cfg.obs.pixels {
            assert_eq!(
                model.decode_pixels(&feat).unwrap().unwrap().dims(),
                [b * t, p.channels, p.size, p.size]
            );
        }
        if let Some(ds) = cfg.obs.state_dim {
            assert_eq!(
                model.decode_state(&feat).unwrap().unwrap().dims(),
                [b * t, ds]
            );
        }
        let ol = model.open_loop(&batch, 2, 3, &mut noise).unwrap();
        assert_eq!(ol.h.dims(), [b, 3, cfg.deter]);
        assert_eq!(ol.members.mean().dims(), [cfg.ensemble, b, 3, cfg.stoch]);
    }
}

#[test]
fn wrong_shaped_inputs_are_errors_not_panics() {
    let cfg = tiny(ObsConfig::mixed(3, 8));
    let model = Rssm::new(cfg.clone(), &Device::Cpu, 0).unwrap();
    let good = synthetic(&cfg, 2, 4, 1, None);
    let mut noise = Noise::new(0);
    assert!(model.loss(&good, &(), 0, &mut noise).is_ok());
    let dev = Device::Cpu;

    let mut b = good.clone();
    b.actions = Tensor::zeros((2, 4, 3), DType::F32, &dev).unwrap();
    assert!(model.loss(&b, &(), 0, &mut noise).is_err());
    let mut b = good.clone();
    b.obs.pixels = None;
    assert!(model.loss(&b, &(), 0, &mut noise).is_err());
    let mut b = good.clone();
    b.obs.pixels = Some(Tensor::zeros((2, 4, 3, 16, 16), DType::F32, &dev).unwrap());
    assert!(model.loss(&b, &(), 0, &mut noise).is_err());
    let mut b = good.clone();
    b.obs.state = Some(Tensor::zeros((2, 4, 3), DType::F64, &dev).unwrap());
    assert!(model.loss(&b, &(), 0, &mut noise).is_err());
    let mut b = good.clone();
    b.grounding = Tensor::zeros((2, 4, 5), DType::F32, &dev).unwrap();
    assert!(model.loss(&b, &(), 0, &mut noise).is_err());
    let mut b = good.clone();
    b.rewards = Tensor::zeros((2, 3), DType::F32, &dev).unwrap();
    assert!(model.loss(&b, &(), 0, &mut noise).is_err());
    let mut b = good.clone();
    b.tasks = Some(vec![0, 1]);
    assert!(
        model.loss(&b, &(), 0, &mut noise).is_err(),
        "tasks without a task embedding"
    );
    assert!(model.open_loop(&good, 0, 2, &mut noise).is_err());
    assert!(model.open_loop(&good, 2, 3, &mut noise).is_err());
    assert!(model.dfm(&good, 3, 2, &mut noise).is_err());

    let start = model.initial_state(3).unwrap();
    assert!(model
        .imagine(
            &start,
            None,
            3,
            |_| Ok(Tensor::zeros((3, 5), DType::F32, &dev)?),
            &mut noise
        )
        .is_err());
    assert!(model
        .imagine(
            &start,
            None,
            0,
            |_| Ok(Tensor::zeros((3, 2), DType::F32, &dev)?),
            &mut noise
        )
        .is_err());
    let bad = girl_rssm::LatentState {
        h: Tensor::zeros((3, 7), DType::F32, &dev).unwrap(),
        z: start.z.clone(),
    };
    assert!(model
        .imagine(
            &bad,
            None,
            3,
            |_| Ok(Tensor::zeros((3, 2), DType::F32, &dev)?),
            &mut noise
        )
        .is_err());

    let prior = model.prior();
    let h = Tensor::zeros((4, cfg.deter), DType::F32, &dev).unwrap();
    assert!(prior
        .members_at(
            &h,
            &Tensor::zeros((4, cfg.d_g + 1), DType::F32, &dev).unwrap()
        )
        .is_err());
    assert!(prior
        .members_at(&h, &Tensor::zeros((3, cfg.d_g), DType::F32, &dev).unwrap())
        .is_err());

    // with a task embedding: tasks are required and range-checked
    let tcfg = tiny(ObsConfig::state(3)).with_tasks(2);
    let tm = Rssm::new(tcfg.clone(), &dev, 0).unwrap();
    let mut b = synthetic(&tcfg, 2, 4, 1, None);
    b.tasks = Some(vec![0, 2]);
    assert!(matches!(
        tm.loss(&b, &(), 0, &mut noise),
        Err(girl_rssm::Error::Traits(
            girl_traits::Error::TaskOutOfRange { task: 2, tasks: 2 }
        ))
    ));
    b.tasks = None;
    assert!(tm.loss(&b, &(), 0, &mut noise).is_err());
}

#[test]
fn ensemble_prior_passes_the_prior_conformance_check() {
    let cfg = tiny(ObsConfig::state(3)).with_tasks(3);
    let model = Rssm::new(cfg.clone(), &Device::Cpu, 5).unwrap();
    let mut noise = Noise::new(1);
    let h = noise
        .randn((7, cfg.deter), DType::F32, &Device::Cpu)
        .unwrap();
    let c = noise
        .randn((7, cfg.cond_dim()), DType::F32, &Device::Cpu)
        .unwrap();
    girl_traits::testing::check_prior(&model.prior(), &h, &c).unwrap();
    // the members differ (independently initialised heads)
    let m = model.prior().members_at(&h, &c).unwrap();
    let d = (m.mean().get(0).unwrap() - m.mean().get(1).unwrap())
        .unwrap()
        .abs()
        .unwrap()
        .sum_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!(d > 0.0);
}
