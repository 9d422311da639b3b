//! Each parameter group gets a non-zero gradient from the losses it should, and none from the
//! others; stop-gradients hold; a frozen group is not updated by the trainer.

mod common;

use candle_core::{Device, Tensor, Var};
use common::{synthetic, tiny};
use girl_rssm::{ModelTrainer, ObsConfig, ParamGroup, Rssm, TrainConfig};
use girl_traits::Noise;
use ParamGroup::*;

fn grad_mass(grads: &candle_core::backprop::GradStore, vars: &[Var]) -> f64 {
    vars.iter()
        .filter_map(|v| grads.get(v.as_tensor()))
        .map(|g| {
            g.abs()
                .unwrap()
                .sum_all()
                .unwrap()
                .to_dtype(candle_core::DType::F64)
                .unwrap()
                .to_scalar::<f64>()
                .unwrap()
        })
        .sum()
}

#[test]
fn each_group_gets_gradient_from_exactly_its_losses() {
    let mut cfg = tiny(ObsConfig::mixed(3, 8)).with_tasks(2);
    // free nats off: the drift term's gradient is the plain KL's (tested below with them on)
    cfg.loss.free_nats = 0.0;
    let model = Rssm::new(cfg.clone(), &Device::Cpu, 3).unwrap();
    let mut batch = synthetic(&cfg, 3, 5, 4, Some(2));
    let c_var = Var::from_tensor(&batch.grounding).unwrap();
    batch.grounding = c_var.as_tensor().clone();
    batch.terminal = Tensor::from_vec(
        vec![0f32, 0., 0., 0., 1., 0., 0., 0., 0., 0., 0., 0., 0., 0., 1.],
        (3, 5),
        &Device::Cpu,
    )
    .unwrap();

    let all = ParamGroup::ALL;
    let expect: [(&str, &[ParamGroup]); 6] = [
        ("recon", &[Encoder, Gru, Posterior, Decoder]),
        ("reward", &[Encoder, Gru, Posterior, Reward]),
        ("continuation", &[Encoder, Gru, Posterior, Continue]),
        ("drift", &[Encoder, Gru, Posterior, PriorBase, PriorGate]),
        ("consistency", &[Encoder, Gru, Posterior, Projector]),
        ("semantic", &[Semantic]),
    ];
    for (term, groups) in expect {
        let loss = model.loss(&batch, &(), 0, &mut Noise::new(8)).unwrap();
        let t = match term {
            "recon" => loss.recon,
            "reward" => loss.reward,
            "continuation" => loss.continuation,
            "drift" => loss.drift,
            "consistency" => loss.consistency,
            _ => loss.semantic,
        };
        let grads = t.backward().unwrap();
        for g in all {
            let mass = grad_mass(&grads, &model.group_vars(g));
            if groups.contains(&g) {
                assert!(mass > 0.0, "{term}: group {g:?} got no gradient");
            } else {
                assert!(mass == 0.0, "{term}: group {g:?} got gradient {mass}");
            }
        }
        // sg(c) in L_cm and in the semantic head; the prior's gate may train the grounder
        let c_mass = grad_mass(&grads, std::slice::from_ref(&c_var));
        match term {
            "drift" => assert!(c_mass > 0.0, "the gate should pass gradient into c"),
            _ => assert!(c_mass == 0.0, "{term}: c got gradient {c_mass}"),
        }
    }
    // the total reaches every group
    let grads = model
        .loss(&batch, &(), 0, &mut Noise::new(8))
        .unwrap()
        .total
        .backward()
        .unwrap();
    for g in all {
        assert!(
            grad_mass(&grads, &model.group_vars(g)) > 0.0,
            "total: {g:?}"
        );
    }
    // with free nats above every position's drift, the prior gets nothing from the total
    cfg.loss.free_nats = 1e6;
    let model = Rssm::new(cfg, &Device::Cpu, 3).unwrap();
    let loss = model.loss(&batch, &(), 0, &mut Noise::new(8)).unwrap();
    let grads = loss.total.backward().unwrap();
    for g in [PriorBase, PriorGate] {
        let mass = grad_mass(&grads, &model.group_vars(g));
        assert!(mass == 0.0, "free nats: {g:?} got gradient {mass}");
    }
    assert!(grad_mass(&grads, &model.group_vars(Decoder)) > 0.0);
}

#[test]
fn frozen_groups_are_not_updated() {
    let cfg = tiny(ObsConfig::state(3));
    let model = Rssm::new(cfg.clone(), &Device::Cpu, 3).unwrap();
    let batch = synthetic(&cfg, 2, 4, 4, None);
    let snapshot = |g: ParamGroup| -> Vec<Vec<f32>> {
        model
            .group_vars(g)
            .iter()
            .map(|v| common::flat(v.as_tensor()))
            .collect()
    };
    let (enc0, dec0) = (snapshot(Encoder), snapshot(Decoder));
    let mut tr = ModelTrainer::new(
        &model,
        TrainConfig {
            frozen: vec![Encoder],
            ..TrainConfig::default()
        },
    )
    .unwrap();
    assert_eq!(
        tr.trainable().len(),
        model.vars().len() - model.group_vars(Encoder).len()
    );
    tr.step(&model, &batch, &(), 0, &mut Noise::new(1)).unwrap();
    assert_eq!(snapshot(Encoder), enc0);
    assert_ne!(snapshot(Decoder), dec0);
}
