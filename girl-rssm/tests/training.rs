//! The world model overfits a small synthetic sequence dataset; seeded runs are reproducible.

mod common;

use candle_core::Device;
use common::{synthetic, tiny};
use girl_rssm::{ModelTrainer, ObsConfig, Rssm, RssmConfig, TrainConfig};
use girl_traits::{DriftStats, Noise, Result, TrustRegion};

/// A region whose β follows the drift (β ← β·(1 + Δ/10)), so that a run's β depends on every
/// step before it; girl-trust's regions are checked against the model in the root crate's tests.
struct DriftFollowing(f64);

impl TrustRegion for DriftFollowing {
    fn beta(&self, _task: usize) -> Result<f64> {
        Ok(self.0)
    }

    fn delta(&self, _task: usize) -> Result<Option<f64>> {
        Ok(None)
    }

    fn update(&mut self, _task: usize, stats: &DriftStats) -> Result<()> {
        stats.validate()?;
        self.0 *= 1.0 + stats.drift / 10.0;
        Ok(())
    }
}

#[test]
fn overfits_a_small_synthetic_dataset() {
    let mut cfg = RssmConfig {
        deter: 32,
        hidden: 32,
        embed: 32,
        ..tiny(ObsConfig::state(3))
    };
    // the plain I-ELBO: with free nats the KL would only be pushed down to 1 nat
    cfg.loss.free_nats = 0.0;
    let model = Rssm::new(cfg.clone(), &Device::Cpu, 0).unwrap();
    let batch = synthetic(&cfg, 8, 12, 1, None);
    let mut tr = ModelTrainer::new(
        &model,
        TrainConfig {
            lr: 3e-3,
            ..TrainConfig::default()
        },
    )
    .unwrap();
    let mut noise = Noise::new(2);
    let mut hist = Vec::new();
    for _ in 0..300 {
        hist.push(tr.step(&model, &batch, &(), 0, &mut noise).unwrap().metrics);
    }
    let first = hist[0];
    let last: Vec<_> = hist[hist.len() - 10..].to_vec();
    let mean =
        |f: fn(&girl_rssm::LossMetrics) -> f64| last.iter().map(f).sum::<f64>() / last.len() as f64;
    let (recon, drift, reward) = (mean(|m| m.recon), mean(|m| m.drift), mean(|m| m.reward));
    assert!(
        recon < first.recon / 10.0,
        "reconstruction {} → {recon}",
        first.recon
    );
    assert!(drift < first.drift / 2.0, "KL {} → {drift}", first.drift);
    assert!(
        reward < first.reward / 5.0,
        "reward {} → {reward}",
        first.reward
    );
}

#[test]
fn seeded_runs_are_reproducible_and_drive_a_trust_region() {
    let cfg = tiny(ObsConfig::state(3));
    let batch = synthetic(&cfg, 2, 6, 1, None);
    let run = || {
        let model = Rssm::new(cfg.clone(), &Device::Cpu, 7).unwrap();
        let mut tr = ModelTrainer::new(&model, TrainConfig::default()).unwrap();
        let mut region = DriftFollowing(1.0);
        let mut noise = Noise::new(3);
        let mut out = Vec::new();
        for step in 0..3 {
            let s = tr
                .step(&model, &batch, &region, step * 100, &mut noise)
                .unwrap();
            region.update(0, &s.stats).unwrap();
            out.push((
                s.metrics.total.to_bits(),
                s.stats.drift.to_bits(),
                region.beta(0).unwrap().to_bits(),
            ));
        }
        out
    };
    assert_eq!(run(), run());
}
