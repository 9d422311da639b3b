//! save → load gives bit-identical outputs; bad weights files are typed errors.

mod common;

use candle_core::Device;
use common::{flat, synthetic, tiny};
use girl_rssm::{Error, ObsConfig, Rssm};
use girl_traits::Noise;

#[test]
fn save_then_load_gives_bit_identical_outputs() {
    let cfg = tiny(ObsConfig::mixed(3, 8)).with_tasks(2);
    let dir = std::env::temp_dir().join(format!("girl-rssm-weights-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("wm.safetensors");
    let a = Rssm::new(cfg.clone(), &Device::Cpu, 11).unwrap();
    a.save(&path).unwrap();
    let b = Rssm::new(cfg.clone(), &Device::Cpu, 12).unwrap();
    let batch = synthetic(&cfg, 2, 5, 3, None);
    let out = |m: &Rssm| {
        let l = m.loss(&batch, &(), 0, &mut Noise::new(4)).unwrap();
        (
            flat(&l.posterior.h),
            flat(&l.posterior.z),
            l.total.to_scalar::<f32>().unwrap().to_bits(),
        )
    };
    assert_ne!(out(&a), out(&b));
    b.load(&path).unwrap();
    assert_eq!(out(&a), out(&b));
    let c = Rssm::from_file(cfg.clone(), &path, &Device::Cpu).unwrap();
    assert_eq!(out(&a), out(&c));
    // no temp file is left behind
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);

    // a file of another config names the offending tensor
    let other = Rssm::new(tiny(ObsConfig::state(3)), &Device::Cpu, 0).unwrap();
    match other.load(&path) {
        Err(Error::Weights { tensor, .. }) => assert!(!tensor.is_empty()),
        e => panic!("expected a weights error, got {e:?}"),
    }
    let mut bigger = cfg.clone();
    bigger.hidden += 1;
    let m = Rssm::new(bigger, &Device::Cpu, 0).unwrap();
    assert!(
        matches!(m.load(&path), Err(Error::Weights { reason, .. }) if reason.contains("shape"))
    );
    assert!(matches!(
        a.load(dir.join("missing.safetensors")),
        Err(Error::Io { .. })
    ));
    std::fs::write(dir.join("junk.safetensors"), b"not safetensors").unwrap();
    assert!(matches!(
        a.load(dir.join("junk.safetensors")),
        Err(Error::Weights { .. })
    ));
    std::fs::remove_dir_all(&dir).unwrap();
}
