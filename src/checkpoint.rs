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

use crate::checksum::FileInfo;
use crate::fsio::{atomic_write, read};
use crate::{Error, Result};

/// The metadata key that named the tensor file's format before the `girl` entry
/// ([`crate::checksum`]: format, and checksums of every tensor and of `state.json`).
const LEGACY_FORMAT_KEY: &str = "girl.format";

/// The format this build writes. Format 2 stores every linear layer (world model, grounders,
/// actor–critic) as girl-nn's `Linear`, `W` `[in, out]`; format 1 (files without the key)
/// stored the grounders' and the actor–critic's `[out, in]`.
pub const FORMAT: u32 = 2;

/// Refuses a file this build would misread: any other format (a square matrix of format 1
/// could not be told from its transpose).
fn check_format(path: &Path, format: u32) -> Result<()> {
    if format != FORMAT {
        return Err(Error::CheckpointFormat {
            path: path.to_path_buf(),
            found: format,
            supported: FORMAT,
        });
    }
    Ok(())
}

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
        let json = serde_json::to_vec_pretty(state)
            .map_err(|e| girl_traits::Error::external("checkpoint state", e))?;
        let mut info = FileInfo::new(FORMAT);
        info.state_crc32 = Some(crate::checksum::crc(&json));
        for (k, t) in &contiguous {
            info.record(k, &safetensors::View::data(t));
        }
        let meta = info.metadata()?;
        let bytes =
            safetensors::tensor::serialize(contiguous.iter().map(|(k, t)| (*k, t)), Some(meta))
                .map_err(|e| girl_traits::Error::external("checkpoint encoding", e))?;
        atomic_write(&dir.join("tensors.safetensors"), &bytes)?;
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
                crate::fsio::crash_point();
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
        let (info, meta) = crate::checksum::read(&tpath, &bytes)?;
        // format 2 files of before the `girl` entry name their format in `girl.format`
        let format = info.as_ref().map(|i| i.format).unwrap_or_else(|| {
            meta.get(LEGACY_FORMAT_KEY)
                .and_then(|f| f.parse::<u32>().ok())
                .unwrap_or(1)
        });
        check_format(&tpath, format)?;
        if let Some(info) = &info {
            let st = safetensors::SafeTensors::deserialize(&bytes)
                .map_err(|e| Error::corrupt(&tpath, e.to_string()))?;
            crate::checksum::verify(&tpath, &st, info)?;
        }
        let spath = dir.join("state.json");
        let sbytes = read(&spath)?;
        if let Some(want) = info.as_ref().and_then(|i| i.state_crc32.as_ref()) {
            let got = crate::checksum::crc(&sbytes);
            if &got != want {
                return Err(Error::corrupt(
                    &spath,
                    format!(
                        "fails its checksum (crc32 {got}, recorded {want} in tensors.safetensors)"
                    ),
                ));
            }
        }
        let state =
            serde_json::from_slice(&sbytes).map_err(|e| Error::corrupt(&spath, e.to_string()))?;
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

    /// A flipped bit in a tensor payload or in the state is an error naming the file.
    #[test]
    fn a_flipped_bit_is_a_typed_error_naming_the_file() {
        let run = tmp("flip");
        let store = CheckpointStore::new(&run, 2);
        let t = Tensor::new(&[1.0f32, 2.0, 3.0, 4.0], &Device::Cpu).unwrap();
        store.save(7, &[("w".into(), t)], &7u64).unwrap();
        let dir = run.join("checkpoints/ckpt-000000000007");
        let f = dir.join("tensors.safetensors");
        let good = std::fs::read(&f).unwrap();
        let mut bad = good.clone();
        let last = bad.len() - 1; // inside the last payload
        bad[last] ^= 0x10;
        std::fs::write(&f, &bad).unwrap();
        let err = store.latest::<u64>(&Device::Cpu).unwrap_err();
        assert!(
            matches!(err, Error::Corrupt { .. })
                && err.to_string().contains("checksum")
                && err.to_string().contains("tensors.safetensors"),
            "{err}"
        );
        std::fs::write(&f, &good).unwrap();
        std::fs::write(dir.join("state.json"), b"8").unwrap();
        let err = store.latest::<u64>(&Device::Cpu).unwrap_err();
        assert!(err.to_string().contains("state.json"), "{err}");
        std::fs::write(dir.join("state.json"), b"7").unwrap();
        assert_eq!(store.latest::<u64>(&Device::Cpu).unwrap().unwrap().state, 7);
        std::fs::remove_dir_all(&run).unwrap();
    }

    #[test]
    fn refuses_other_formats() {
        let run = tmp("fmt");
        let store = CheckpointStore::new(&run, 2);
        let m = Tensor::zeros((3, 3), candle_core::DType::F32, &Device::Cpu).unwrap();
        store
            .save(5, &[("grounder.0".into(), m.clone())], &5u64)
            .unwrap();
        assert_eq!(store.latest::<u64>(&Device::Cpu).unwrap().unwrap().step, 5);
        // the same tensors without the format key: a format-1 file
        let f = run.join("checkpoints/ckpt-000000000005/tensors.safetensors");
        let old = safetensors::tensor::serialize([("grounder.0", &m)], None).unwrap();
        std::fs::write(&f, old).unwrap();
        let err = store.latest::<u64>(&Device::Cpu).unwrap_err();
        assert!(
            matches!(err, Error::CheckpointFormat { found: 1, .. })
                && err.to_string().contains("ckpt-000000000005"),
            "{err}"
        );
        // a newer format
        let v = Tensor::zeros(3, candle_core::DType::F32, &Device::Cpu).unwrap();
        let meta = FileInfo::new(99).metadata().unwrap();
        let new = safetensors::tensor::serialize([("w", &v)], Some(meta)).unwrap();
        std::fs::write(&f, new).unwrap();
        let err = store.latest::<u64>(&Device::Cpu).unwrap_err();
        assert!(
            matches!(err, Error::CheckpointFormat { found: 99, .. }),
            "{err}"
        );
        std::fs::remove_dir_all(&run).unwrap();
    }
}
