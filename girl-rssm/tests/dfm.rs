//! DFM(L) is 0 when the prior heads reproduce the posterior exactly and grows as the prior is
//! perturbed; it runs for L = 1000.

mod common;

use candle_core::{DType, Device, Tensor};
use common::{synthetic, tiny};
use girl_rssm::{ObsConfig, Rssm};
use girl_traits::Noise;

/// Weights under which every prior member equals the posterior at every h: the posterior ignores
/// the observation, the GRU ignores z (so the open-loop h equals the filtering h), the gates are
/// shut, and every member copies the posterior head.
fn prior_equals_posterior(model: &Rssm) {
    let cfg = model.config();
    let (k, d) = (cfg.ensemble, cfg.stoch);
    let v = |n: &str| model.var(n).unwrap_or_else(|| panic!("{n}"));
    let zero = |n: &str| v(n).set(&v(n).as_tensor().zeros_like().unwrap()).unwrap();
    zero("posterior.embed.weight");
    zero("prior.gate.g.weight");
    let gru = v("gru.0.weight").as_tensor().clone();
    let rest = gru.narrow(0, d, gru.dim(0).unwrap() - d).unwrap();
    let z_rows = gru.narrow(0, 0, d).unwrap().zeros_like().unwrap();
    v("gru.0.weight")
        .set(&Tensor::cat(&[&z_rows, &rest], 0).unwrap())
        .unwrap();
    let tile = |t: &Tensor| Tensor::cat(&vec![t; k], t.rank() - 1).unwrap();
    v("prior.base.0.weight")
        .set(&tile(v("posterior.h.weight").as_tensor()))
        .unwrap();
    v("prior.base.0.bias")
        .set(&tile(v("posterior.h.bias").as_tensor()))
        .unwrap();
    let w = v("posterior.out.weight").as_tensor().clone();
    v("prior.base.1.weight")
        .set(&Tensor::stack(&vec![&w; k], 0).unwrap())
        .unwrap();
    let b = v("posterior.out.bias")
        .as_tensor()
        .reshape((1, 2 * d))
        .unwrap();
    v("prior.base.1.bias")
        .set(&Tensor::stack(&vec![&b; k], 0).unwrap())
        .unwrap();
}

#[test]
fn dfm_is_zero_for_a_prior_that_reproduces_the_posterior_and_grows_with_perturbation() {
    let cfg = tiny(ObsConfig::state(3));
    let model = Rssm::new(cfg.clone(), &Device::Cpu, 1).unwrap();
    let batch = synthetic(&cfg, 4, 20, 2, Some(12));
    let before = model.dfm(&batch, 4, 16, &mut Noise::new(0)).unwrap();
    assert!(before.dfm > 1e-3, "a random prior drifts: {}", before.dfm);
    prior_equals_posterior(&model);
    let exact = model.dfm(&batch, 4, 16, &mut Noise::new(0)).unwrap();
    assert_eq!(exact.per_step.len(), 16);
    assert!(exact.dfm.abs() < 1e-5, "DFM = {}", exact.dfm);

    let w0 = model
        .var("prior.base.1.weight")
        .unwrap()
        .as_tensor()
        .copy()
        .unwrap();
    let dir = Noise::new(5)
        .randn(w0.dims(), DType::F32, &Device::Cpu)
        .unwrap();
    let mut last = exact.dfm;
    for eps in [0.01, 0.05, 0.2, 0.5] {
        model
            .var("prior.base.1.weight")
            .unwrap()
            .set(&(&w0 + (&dir * eps).unwrap()).unwrap())
            .unwrap();
        let d = model.dfm(&batch, 4, 16, &mut Noise::new(0)).unwrap().dfm;
        assert!(
            d > last,
            "DFM should grow with the perturbation: {d} after {last} at ε = {eps}"
        );
        last = d;
    }
}

#[test]
fn dfm_runs_for_a_thousand_steps() {
    let cfg = tiny(ObsConfig::state(3));
    let model = Rssm::new(cfg.clone(), &Device::Cpu, 1).unwrap();
    let batch = synthetic(&cfg, 2, 1005, 2, None);
    let d = model.dfm(&batch, 5, 1000, &mut Noise::new(0)).unwrap();
    assert_eq!(d.per_step.len(), 1000);
    assert!(d.dfm.is_finite() && d.dfm > 0.0);
}
