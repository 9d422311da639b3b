//! Weights as safetensors: atomic save (temp file + rename), strict load.

use std::collections::HashMap;
use std::path::Path;

use candle_core::Tensor;

use crate::error::{Error, Result};
use crate::model::Rssm;

impl Rssm {
    /// Writes every variable to `path` as safetensors, atomically: a temp file beside it,
    /// then a rename.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let map: HashMap<String, Tensor> = self
            .vars
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().detach()))
            .collect();
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(format!(".tmp{}", std::process::id()));
        let tmp = std::path::PathBuf::from(tmp);
        candle_core::safetensors::save(&map, &tmp).map_err(|e| Error::Io {
            path: tmp.clone(),
            source: std::io::Error::other(e.to_string()),
        })?;
        std::fs::rename(&tmp, path).map_err(|source| {
            let _ = std::fs::remove_file(&tmp);
            Error::Io {
                path: path.to_path_buf(),
                source,
            }
        })
    }

    /// Loads weights saved by [`Rssm::save`] into this model. Every variable must be present with
    /// its shape and dtype and no other tensor may be in the file; nothing is changed unless all
    /// checks pass.
    pub fn load(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        if !path.exists() {
            return Err(Error::Io {
                path: path.to_path_buf(),
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
            });
        }
        let file =
            candle_core::safetensors::load(path, &self.device).map_err(|e| Error::Weights {
                path: path.to_path_buf(),
                tensor: "*".into(),
                reason: format!("not a readable safetensors file: {e}"),
            })?;
        let err = |tensor: &str, reason: String| Error::Weights {
            path: path.to_path_buf(),
            tensor: tensor.to_string(),
            reason,
        };
        for (name, var) in &self.vars {
            let t = file.get(name).ok_or_else(|| err(name, "missing".into()))?;
            if t.dims() != var.dims() {
                return Err(err(
                    name,
                    format!("shape {:?}, the model has {:?}", t.dims(), var.dims()),
                ));
            }
            if t.dtype() != var.dtype() {
                return Err(err(
                    name,
                    format!("dtype {:?}, the model has {:?}", t.dtype(), var.dtype()),
                ));
            }
        }
        if let Some(extra) = file.keys().find(|k| !self.vars.contains_key(*k)) {
            return Err(err(
                extra,
                "not a parameter of this model (different config?)".into(),
            ));
        }
        for (name, var) in &self.vars {
            var.set(&file[name])?;
        }
        Ok(())
    }

    /// A model of config `cfg` with the weights of `path`.
    pub fn from_file(
        cfg: crate::RssmConfig,
        path: impl AsRef<Path>,
        device: &candle_core::Device,
    ) -> Result<Self> {
        let model = Rssm::new(cfg, device, 0)?;
        model.load(path)?;
        Ok(model)
    }
}
