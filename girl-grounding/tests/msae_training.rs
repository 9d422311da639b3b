//! The MSAE's masked reconstruction loss falls when it pretrains on a periodic signal.

use candle_core::Device;
use girl_grounding::{MsaeConfig, PretrainConfig, WindowDataset};
use girl_traits::Noise;

#[test]
fn msae_loss_falls_on_a_periodic_signal() {
    // Twelve episodes of a 3-d oscillator (sin, cos, sin 2ωt) with random phases and speeds.
    let mut noise = Noise::new(11);
    let episodes: Vec<Vec<Vec<f32>>> = (0..12)
        .map(|_| {
            let phase: f32 = rand::Rng::random_range(noise.rng(), 0.0..std::f32::consts::TAU);
            let omega: f32 = rand::Rng::random_range(noise.rng(), 0.3..0.6);
            (0..40)
                .map(|t| {
                    let a = phase + omega * t as f32;
                    vec![a.sin(), a.cos(), (2.0 * a).sin()]
                })
                .collect()
        })
        .collect();
    let data = WindowDataset::from_episodes(&episodes, 16, &Device::Cpu).unwrap();
    let g = MsaeConfig {
        seed: 3,
        ..MsaeConfig::small(3)
    }
    .build(&Device::Cpu)
    .unwrap();
    let cfg = PretrainConfig {
        steps: 150,
        lr: 1e-3,
        batch: 32,
        log_every: 25,
    };
    let report = g.pretrain(&data, &cfg, &mut Noise::new(4)).unwrap();
    assert_eq!(report.losses.len(), 6);
    let (first, last) = (report.losses[0], *report.losses.last().unwrap());
    assert!(last < 0.5 * first, "MSAE loss {:?}", report.losses);
}
