//! Checkpoints: tensors (weights, optimiser moments) as safetensors plus a JSON state (trust
//! region, RNG streams, counters, replay position), written atomically.
//!
//! Layout inside a run directory:
//! ```text
//! checkpoints/ckpt-000000012000/tensors.safetensors
//! checkpoints/ckpt-000000012000/state.json
//! checkpoints/LATEST            ← names the newest complete checkpoint; written last
//! ```
//! A checkpoint directory is complete before `LATEST` points to it, so a crash while saving
//! leaves the previous checkpoint in charge. The newest `keep` checkpoints are kept.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use serde::{de::DeserializeOwned, Serialize};

use crate::fsio::{atomic_write, read};
use crate::{Error, Result};

/// Where a run's checkpoints live.
#[derive(Clone, Debug)]
pub struct CheckpointStore {
    dir: PathBuf,
    keep: usize,
}

/// A loaded checkpoint.
#[derive(Debug)]
pub struct Checkpoint<S> {
    /// The step it was taken at.
    pub step: u64,
    /// Its tensors by name.
    pub tensors: HashMap<String, Tensor>,
    /// Its JSON state.
    pub state: S,
}

impl CheckpointStore {
    /// The store under `run_dir/checkpoints`, keeping the newest `keep` (at least 1).
    pub fn new(run_dir: &Path, keep: usize) -> Self {
        Self {
            dir: run_dir.join("checkpoints"),
            keep: keep.max(1),
        }
    }

    fn name(step: u64) -> String {
        format!("ckpt-{step:012}")
    }

    /// Writes a checkpoint for `step` and makes it the latest.
    pub fn save<S: Serialize>(
        &self,
        step: u64,
        tensors: &[(String, Tensor)],
        state: &S,
    ) -> Result<PathBuf> {
        let dir = self.dir.join(Self::name(step));
        let mut sorted: Vec<(&str, &Tensor)> =
            tensors.iter().map(|(k, t)| (k.as_str(), t)).collect();
        sorted.sort_by(|a, b| a.0.cmp(b.0));
        let contiguous: Vec<(&str, Tensor)> = sorted
            .into_iter()
            .map(|(k, t)| Ok((k, t.contiguous()?)))
            .collect::<std::result::Result<_, candle_core::Error>>()?;
        let bytes = safetensors::tensor::serialize(contiguous.iter().map(|(k, t)| (*k, t)), None)
            .map_err(|e| girl_traits::Error::external("checkpoint encoding", e))?;
        atomic_write(&dir.join("tensors.safetensors"), &bytes)?;
        let json = serde_json::to_vec_pretty(state)
            .map_err(|e| girl_traits::Error::external("checkpoint state", e))?;
        atomic_write(&dir.join("state.json"), &json)?;
        atomic_write(&self.dir.join("LATEST"), Self::name(step).as_bytes())?;
        self.prune()?;
        Ok(dir)
    }

    fn prune(&self) -> Result<()> {
        let mut names: Vec<String> = std::fs::read_dir(&self.dir)
            .map_err(|e| Error::io(&self.dir, e))?
            .flatten()
            .map(|e| e.file_name().to_string_lossy().to_string())
            .filter(|n| n.starts_with("ckpt-"))
            .collect();
        names.sort();
        let latest = self.latest_name()?;
        let excess = names.len().saturating_sub(self.keep);
        for n in names.into_iter().take(excess) {
            if Some(&n) != latest.as_ref() {
                let _ = std::fs::remove_dir_all(self.dir.join(n));
            }
        }
        Ok(())
    }

    fn latest_name(&self) -> Result<Option<String>> {
        let p = self.dir.join("LATEST");
        if !p.exists() {
            return Ok(None);
        }
        let name = String::from_utf8(read(&p)?).map_err(|_| Error::corrupt(&p, "not UTF-8"))?;
        let name = name.trim().to_string();
        if !name.starts_with("ckpt-") {
            return Err(Error::corrupt(&p, format!("names `{name}`")));
        }
        Ok(Some(name))
    }

    /// Whether a checkpoint exists.
    pub fn exists(&self) -> bool {
        self.dir.join("LATEST").exists()
    }

    /// Loads the latest checkpoint onto `device`; `None` when there is none. A missing or
    /// damaged file is an error naming it.
    pub fn latest<S: DeserializeOwned>(&self, device: &Device) -> Result<Option<Checkpoint<S>>> {
        let Some(name) = self.latest_name()? else {
            return Ok(None);
        };
        let step: u64 = name["ckpt-".len()..]
            .parse()
            .map_err(|_| Error::corrupt(self.dir.join("LATEST"), format!("bad name {name}")))?;
        let dir = self.dir.join(&name);
        let tpath = dir.join("tensors.safetensors");
        let bytes = read(&tpath)?;
        let tensors = candle_core::safetensors::load_buffer(&bytes, device)
            .map_err(|e| Error::corrupt(&tpath, e.to_string()))?;
        let spath = dir.join("state.json");
        let state = serde_json::from_slice(&read(&spath)?)
            .map_err(|e| Error::corrupt(&spath, e.to_string()))?;
        Ok(Some(Checkpoint {
            step,
            tensors,
            state,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("girl-ckpt-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn round_trip_keeps_the_newest_and_reports_damage() {
        let run = tmp("rt");
        let store = CheckpointStore::new(&run, 2);
        assert!(store.latest::<u64>(&Device::Cpu).unwrap().is_none());
        for step in [10u64, 20, 30] {
            let t = Tensor::new(&[step as f32, 1.5], &Device::Cpu).unwrap();
            store.save(step, &[("w".into(), t)], &step).unwrap();
        }
        let c = store.latest::<u64>(&Device::Cpu).unwrap().unwrap();
        assert_eq!((c.step, c.state), (30, 30));
        assert_eq!(c.tensors["w"].to_vec1::<f32>().unwrap(), vec![30.0, 1.5]);
        let kept = std::fs::read_dir(run.join("checkpoints"))
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .starts_with("ckpt-")
            })
            .count();
        assert_eq!(kept, 2);
        // truncate the newest tensors file: a clear error naming it
        let f = run.join("checkpoints/ckpt-000000000030/tensors.safetensors");
        let b = std::fs::read(&f).unwrap();
        std::fs::write(&f, &b[..b.len() - 3]).unwrap();
        let err = store.latest::<u64>(&Device::Cpu).unwrap_err();
        assert!(
            matches!(err, Error::Corrupt { .. }) && err.to_string().contains("ckpt-000000000030"),
            "{err}"
        );
        std::fs::remove_dir_all(&run).unwrap();
    }
}
