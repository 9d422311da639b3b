//! Reading and writing safetensors files: named look-ups with errors that name the file and
//! the tensor, and atomic saves (temp file + rename).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor, Var};

use crate::{GroundingError, Result};

/// The tensors of one safetensors file, looked up by name with checked shapes.
pub struct Weights {
    file: PathBuf,
    tensors: HashMap<String, Tensor>,
    prefix: String,
}

impl Weights {
    /// Reads `file` onto `device`. A missing or unreadable file is an error naming it.
    pub fn load(file: impl AsRef<Path>, device: &Device) -> Result<Self> {
        let file = file.as_ref().to_path_buf();
        if !file.is_file() {
            return Err(GroundingError::weights(&file, "*", "file not found"));
        }
        let tensors = candle_core::safetensors::load(&file, device).map_err(|e| {
            GroundingError::weights(&file, "*", format!("not a readable safetensors file: {e}"))
        })?;
        Ok(Self {
            file,
            tensors,
            prefix: String::new(),
        })
    }

    /// Wraps tensors already in memory (`file` is only used in error messages).
    pub fn from_tensors(file: impl Into<PathBuf>, tensors: HashMap<String, Tensor>) -> Self {
        Self {
            file: file.into(),
            tensors,
            prefix: String::new(),
        }
    }

    /// The file the tensors came from.
    pub fn file(&self) -> &Path {
        &self.file
    }

    /// Whether a tensor `name` (after the prefix) exists.
    pub fn contains(&self, name: &str) -> bool {
        self.tensors.contains_key(&format!("{}{name}", self.prefix))
    }

    /// Looks every name up under `prefix` from now on (e.g. `"dinov2."` for a checkpoint saved
    /// from a model with a head).
    pub fn set_prefix(&mut self, prefix: impl Into<String>) {
        self.prefix = prefix.into();
    }

    /// The names in the file.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(String::as_str)
    }

    /// The tensor `name` as `f32`, which must have shape `dims`.
    pub fn get(&self, name: &str, dims: &[usize]) -> Result<Tensor> {
        let full = format!("{}{name}", self.prefix);
        let t = self
            .tensors
            .get(&full)
            .ok_or_else(|| GroundingError::weights(&self.file, &full, "missing"))?;
        if t.dims() != dims {
            return Err(GroundingError::weights(
                &self.file,
                &full,
                format!("shape {:?}, expected {dims:?}", t.dims()),
            ));
        }
        match t.dtype() {
            DType::F32 => Ok(t.clone()),
            DType::F16 | DType::BF16 | DType::F64 => Ok(t.to_dtype(DType::F32)?),
            other => Err(GroundingError::weights(
                &self.file,
                &full,
                format!("dtype {other:?}, expected a float type"),
            )),
        }
    }
}

/// Writes named tensors to `path` atomically: a temp file beside it, then a rename.
pub fn save_tensors(path: impl AsRef<Path>, tensors: &HashMap<String, Tensor>) -> Result<()> {
    let path = path.as_ref();
    let tmp = path.with_extension("safetensors.tmp");
    candle_core::safetensors::save(tensors, &tmp)?;
    std::fs::rename(&tmp, path).map_err(|source| GroundingError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Saves trainable variables by name (atomic).
pub fn save_vars(path: impl AsRef<Path>, vars: &[(String, Var)]) -> Result<()> {
    let map = vars
        .iter()
        .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
        .collect();
    save_tensors(path, &map)
}

/// Loads trainable variables by name from `path`; every name must be present with the
/// variable's shape.
pub fn load_vars(path: impl AsRef<Path>, vars: &[(String, Var)]) -> Result<()> {
    let device = vars
        .first()
        .map(|(_, v)| v.device().clone())
        .unwrap_or(Device::Cpu);
    let w = Weights::load(path, &device)?;
    for (name, var) in vars {
        let t = w.get(name, var.dims())?.to_dtype(var.dtype())?;
        var.set(&t)?;
    }
    Ok(())
}

/// Frames (HWC `u8`, all the same shape) as a `[N, C, H, W]` `f32` tensor in `[0, 1]`.
pub fn images_to_tensor(images: &[girl_traits::Image], device: &Device) -> Result<Tensor> {
    let first = images
        .first()
        .ok_or_else(|| GroundingError::invalid("images", "empty batch"))?
        .space;
    let mut data = Vec::with_capacity(images.len() * first.len());
    for (i, img) in images.iter().enumerate() {
        if img.space != first || img.data.len() != first.len() {
            return Err(girl_traits::Error::shape(format!("image {i}"), first, img.space).into());
        }
        data.extend(img.data.iter().map(|b| f32::from(*b) / 255.0));
    }
    let t = Tensor::from_vec(
        data,
        (images.len(), first.height, first.width, first.channels),
        device,
    )?;
    Ok(t.permute((0, 3, 1, 2))?.contiguous()?)
}

/// Reads an 8-bit PNG (grey, grey+alpha, RGB or RGBA; alpha dropped, grey kept as 1 channel)
/// into a [`girl_traits::Image`].
pub fn read_png(path: impl AsRef<Path>) -> Result<girl_traits::Image> {
    let path = path.as_ref();
    let io = |source| GroundingError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let bad = |e: png::DecodingError| GroundingError::Io {
        path: path.to_path_buf(),
        source: std::io::Error::new(std::io::ErrorKind::InvalidData, e),
    };
    let mut reader = decoder.read_info().map_err(bad)?;
    let mut buf = vec![0u8; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).map_err(bad)?;
    let (w, h) = (info.width as usize, info.height as usize);
    let src_c = info.color_type.samples();
    let out_c = if src_c <= 2 { 1 } else { 3 };
    let mut data = Vec::with_capacity(w * h * out_c);
    for px in buf[..info.buffer_size()].chunks(src_c) {
        data.extend_from_slice(&px[..out_c]);
    }
    Ok(girl_traits::Image {
        space: girl_traits::PixelSpace {
            height: h,
            width: w,
            channels: out_c,
        },
        data,
    })
}
