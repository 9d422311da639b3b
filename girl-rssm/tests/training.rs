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

/// `loss.semantic_prior = 1` conditions the loss's prior on `sg Ψ(h)` at every position: its
/// drift no longer depends on the batch's grounding (at 0 it does), while the semantic head's
/// regression still reads it. The open-loop roll on Ψ(h) likewise ignores the real `c_t`.
#[test]
fn the_semantic_prior_conditions_on_psi_not_on_the_real_grounding() {
    let mut cfg = tiny(ObsConfig::state(3));
    let batch = synthetic(&cfg, 3, 12, 4, Some(7));
    let mut moved = batch.clone();
    moved.grounding = batch.grounding.affine(3.0, 0.5).unwrap();
    let terms = |cfg: &RssmConfig, b: &girl_rssm::SequenceBatch| {
        let model = Rssm::new(cfg.clone(), &Device::Cpu, 1).unwrap();
        let l = model
            .loss(b, &DriftFollowing(1.0), 0, &mut Noise::new(0))
            .unwrap();
        let v = |t: &candle_core::Tensor| t.to_scalar::<f32>().unwrap();
        (v(&l.drift), v(&l.semantic))
    };
    let (d0, s0) = terms(&cfg, &batch);
    let (d0_moved, s0_moved) = terms(&cfg, &moved);
    assert!(
        (d0 - d0_moved).abs() > 1e-4,
        "the real c_t conditions the prior"
    );
    assert!((s0 - s0_moved).abs() > 1e-4);
    cfg.loss.semantic_prior = 1.0;
    let (d1, s1) = terms(&cfg, &batch);
    let (d1_moved, s1_moved) = terms(&cfg, &moved);
    assert_eq!(d1, d1_moved, "Ψ(h) conditions the prior, not c_t");
    assert_ne!(d1, d0);
    assert_eq!(s1, s0, "the semantic regression is the same");
    assert_eq!(s1_moved, s0_moved);
    cfg.loss.semantic_prior = 1.5;
    assert!(cfg.validate().is_err());

    cfg.loss.semantic_prior = 0.0;
    let model = Rssm::new(cfg.clone(), &Device::Cpu, 1).unwrap();
    let roll = |b: &girl_rssm::SequenceBatch, g| {
        let ol = model
            .open_loop_with(b, 4, 6, g, &mut Noise::new(1))
            .unwrap();
        common::flat(&ol.h)
    };
    use girl_rssm::RollGrounding::{Real, Semantic};
    assert_eq!(roll(&batch, Semantic), roll(&moved, Semantic));
    assert_ne!(roll(&batch, Real), roll(&moved, Real));
}
