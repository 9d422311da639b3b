//! Files that say what they are: a safetensors file written by this crate carries one metadata
//! entry, `girl`, a JSON object with its format version, a CRC-32 of every tensor payload (and,
//! for a checkpoint, of its `state.json`), checked when the file is read: a flipped bit anywhere
//! in a payload is an error naming the file instead of a silently different weight or
//! transition. One entry, its maps sorted, so that the same contents give the same bytes
//! (safetensors writes its metadata map in hash order).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// The metadata key.
pub(crate) const KEY: &str = "girl";

/// What the `girl` metadata entry records.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub(crate) struct FileInfo {
    /// The file's format version (its kind's own numbering).
    pub format: u32,
    /// A replay chunk's first row.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub first_row: Option<u64>,
    /// A checkpoint's `state.json` checksum.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state_crc32: Option<String>,
    /// Every tensor's payload checksum, by name.
    #[serde(default)]
    pub crc32: BTreeMap<String, String>,
}

impl FileInfo {
    /// An entry of format `format`, no checksums yet.
    pub(crate) fn new(format: u32) -> Self {
        Self {
            format,
            ..Self::default()
        }
    }

    /// Records the checksum of tensor `name`'s payload `data`.
    pub(crate) fn record(&mut self, name: &str, data: &[u8]) {
        self.crc32.insert(name.to_string(), crc(data));
    }

    /// The safetensors metadata holding this entry.
    pub(crate) fn metadata(&self) -> Result<HashMap<String, String>> {
        let json = serde_json::to_string(self)
            .map_err(|e| girl_traits::Error::external("file metadata", e))?;
        Ok(HashMap::from([(KEY.to_string(), json)]))
    }
}

/// The checksum's hex form.
pub(crate) fn crc(bytes: &[u8]) -> String {
    format!("{:08x}", crc32fast::hash(bytes))
}

/// The metadata of the safetensors file `bytes` (read from `path`): its `girl` entry, if any,
/// and every other key (the keys files written before the entry used).
pub(crate) fn read(
    path: &Path,
    bytes: &[u8],
) -> Result<(Option<FileInfo>, HashMap<String, String>)> {
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| Error::corrupt(path, e.to_string()))?;
    let meta = header.metadata().clone().unwrap_or_default();
    let info = meta
        .get(KEY)
        .map(|j| {
            serde_json::from_str::<FileInfo>(j)
                .map_err(|e| Error::corrupt(path, format!("metadata `{KEY}`: {e}")))
        })
        .transpose()?;
    Ok((info, meta))
}

/// Checks every tensor payload of the safetensors file `st` (read from `path`) against the
/// checksums `info` records: every tensor must have one, and match it.
pub(crate) fn verify(
    path: &Path,
    st: &safetensors::SafeTensors<'_>,
    info: &FileInfo,
) -> Result<()> {
    for (name, view) in st.tensors() {
        let Some(want) = info.crc32.get(&name) else {
            return Err(Error::corrupt(
                path,
                format!("tensor `{name}` has no checksum"),
            ));
        };
        let got = crc(view.data());
        if &got != want {
            return Err(Error::corrupt(
                path,
                format!("tensor `{name}` fails its checksum (crc32 {got}, recorded {want}): the file was damaged after it was written"),
            ));
        }
    }
    Ok(())
}
