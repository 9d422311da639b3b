//! The replay on disk: a directory of safetensors chunks of `chunk_steps` rows each, written
//! atomically as they fill and never changed after, the partial last chunk as a tail named by
//! the rows pushed (`tail-000000012345.safetensors`), and `manifest.json` (layout, capacity,
//! chunk size, rows pushed). Loading rebuilds the ring slot for slot, up to the position a
//! checkpoint recorded ([`Replay::load_at`]): a save that a crash cut short, or one newer than
//! the checkpoint, is never read. Files are deleted only by [`Replay::prune`], which a run calls
//! after its checkpoint has committed the new position.

use std::path::Path;

use girl_traits::Error as TraitsError;

use safetensors::tensor::{Dtype, TensorView};
use serde::{Deserialize, Serialize};

use super::{Columns, Replay, ReplayConfig, StepLayout, StepRecord};
use crate::checksum::FileInfo;
use crate::fsio::{atomic_write, read, read_json, write_json};
use crate::{Error, Result};

/// The chunk format this build writes and reads: columns `states`, `pixels`, `actions`,
/// `features`, `rewards`, `first`, `terminal`, `tasks`, each with its checksum, in the `girl`
/// metadata entry ([`crate::checksum`]). Chunks without the entry (written before it) are read as
/// this format without checksums, their first row from the `first_row` key.
const FORMAT: u32 = 1;

/// What `manifest.json` in a replay directory records.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
struct Manifest {
    layout: StepLayout,
    capacity: usize,
    chunk_steps: usize,
    total: u64,
}

impl Replay {
    fn chunk_name(k: u64) -> String {
        format!("chunk-{k:010}.safetensors")
    }

    fn tail_name(total: u64) -> String {
        format!("tail-{total:012}.safetensors")
    }

    /// Rows `[from, to)` (global indices, all stored) as a safetensors file.
    fn encode_rows(&self, from: u64, to: u64) -> Result<Vec<u8>> {
        let l = self.layout;
        let px = l.pixels.map_or(0, |p| p.len());
        let rows = (to - from) as usize;
        let b = self.gather(&[from], rows, false);
        let flag = |v: &[f32]| v.iter().map(|x| u8::from(*x > 0.5)).collect::<Vec<u8>>();
        let cols = Columns {
            first: flag(&b.is_first),
            terminal: flag(&b.is_terminal),
            states: b.states,
            pixels: b.pixels,
            actions: b.actions,
            rewards: b.rewards,
            tasks: b.tasks,
            features: b.features,
        };
        let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let u32s = |v: &[u32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let owned: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
            (
                "states",
                Dtype::F32,
                vec![rows, l.state_dim],
                f32s(&cols.states),
            ),
            ("pixels", Dtype::U8, vec![rows, px], cols.pixels),
            (
                "actions",
                Dtype::F32,
                vec![rows, l.action_dim],
                f32s(&cols.actions),
            ),
            (
                "features",
                Dtype::F32,
                vec![rows, l.feature_dim],
                f32s(&cols.features),
            ),
            ("rewards", Dtype::F32, vec![rows], f32s(&cols.rewards)),
            ("first", Dtype::U8, vec![rows], cols.first),
            ("terminal", Dtype::U8, vec![rows], cols.terminal),
            ("tasks", Dtype::U32, vec![rows], u32s(&cols.tasks)),
        ];
        let views = owned
            .iter()
            .map(|(n, d, s, b)| TensorView::new(*d, s.clone(), b).map(|v| (n.to_string(), v)))
            .collect::<std::result::Result<Vec<_>, _>>()
            .map_err(|e| TraitsError::external("replay chunk encoding", e))?;
        let mut info = FileInfo::new(FORMAT);
        info.first_row = Some(from);
        for (name, _, _, bytes) in &owned {
            info.record(name, bytes);
        }
        let meta = info.metadata()?;
        safetensors::tensor::serialize(views, Some(meta))
            .map_err(|e| TraitsError::external("replay chunk encoding", e).into())
    }

    /// Saves to `dir`: complete chunks not yet on disk (immutable files), the partial last chunk
    /// as `tail-<total>`, and `manifest.json`, each written atomically. Nothing is deleted: a
    /// checkpoint that still names an older position can load it ([`Replay::prune`] removes what
    /// no position needs once the new one is committed). Cost is proportional to the steps added
    /// since the last save.
    pub fn save(&mut self, dir: &Path) -> Result<()> {
        let cs = self.config.chunk_steps as u64;
        let oldest = self.total - self.len() as u64;
        let complete = self.total / cs;
        for k in self.saved_chunks.max(oldest / cs)..complete {
            let from = (k * cs).max(oldest);
            let bytes = self.encode_rows(from, (k + 1) * cs)?;
            atomic_write(&dir.join(Self::chunk_name(k)), &bytes)?;
        }
        self.saved_chunks = complete;
        let tail = self.encode_rows((complete * cs).max(oldest), self.total)?;
        atomic_write(&dir.join(Self::tail_name(self.total)), &tail)?;
        let manifest = Manifest {
            layout: self.layout,
            capacity: self.config.capacity,
            chunk_steps: self.config.chunk_steps,
            total: self.total,
        };
        write_json(&dir.join("manifest.json"), &manifest)
    }

    /// Deletes from `dir` what loading this replay's position does not read: chunks that fell
    /// out of the ring and every other tail. Call it after the checkpoint that records
    /// [`Replay::total`] is committed.
    pub fn prune(&self, dir: &Path) -> Result<()> {
        let cs = self.config.chunk_steps as u64;
        let oldest = self.total - self.len() as u64;
        let keep_tail = Self::tail_name(self.total);
        let Ok(entries) = std::fs::read_dir(dir) else {
            return Ok(());
        };
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            let stale_chunk = name
                .strip_prefix("chunk-")
                .and_then(|s| s.strip_suffix(".safetensors"))
                .and_then(|s| s.parse::<u64>().ok())
                .is_some_and(|k| (k + 1) * cs <= oldest || k >= self.total / cs);
            let stale_tail =
                (name.starts_with("tail") && name.ends_with(".safetensors")) && name != keep_tail;
            if stale_chunk || stale_tail {
                crate::fsio::remove(&e.path());
            }
        }
        Ok(())
    }

    /// Rebuilds the newest replay saved by [`Replay::save`] in `dir` (the position its manifest
    /// records); the layout and chunk size must match, the capacity comes from `config` (it must
    /// be the saved one for an exact resume).
    pub fn load(dir: &Path, layout: StepLayout, config: ReplayConfig) -> Result<Self> {
        Self::load_at(dir, layout, config, None)
    }

    /// Rebuilds the replay as it was when `total` rows had been pushed (the position a
    /// checkpoint records; `None`: the manifest's), from the chunks before it and its tail.
    /// Rows saved after that position are not read.
    pub fn load_at(
        dir: &Path,
        layout: StepLayout,
        config: ReplayConfig,
        total: Option<u64>,
    ) -> Result<Self> {
        let mpath = dir.join("manifest.json");
        let mut manifest: Manifest = read_json(&mpath)?;
        if let Some(total) = total {
            manifest.total = total;
        }
        if manifest.layout != layout
            || manifest.chunk_steps != config.chunk_steps
            || manifest.capacity != config.capacity
        {
            return Err(Error::corrupt(
                &mpath,
                format!("saved {manifest:?} does not match layout {layout:?} and {config:?}"),
            ));
        }
        let mut replay = Self::new(layout, config)?;
        let cs = replay.config.chunk_steps as u64;
        let len = manifest.total.min(replay.config.capacity as u64);
        let oldest = manifest.total - len;
        replay.total = oldest;
        if oldest > 0 {
            // slots are g mod capacity: size the columns for the full ring first
            let cap = replay.config.capacity;
            let px = layout.pixels.map_or(0, |p| p.len());
            let c = &mut replay.cols;
            c.states.resize(cap * layout.state_dim, 0.0);
            c.pixels.resize(cap * px, 0);
            c.actions.resize(cap * layout.action_dim, 0.0);
            c.features.resize(cap * layout.feature_dim, 0.0);
            c.rewards.resize(cap, 0.0);
            c.first.resize(cap, 0);
            c.terminal.resize(cap, 0);
            c.tasks.resize(cap, 0);
        }
        let complete = manifest.total / cs;
        let mut files: Vec<_> = (oldest / cs..complete)
            .map(|k| dir.join(Self::chunk_name(k)))
            .collect();
        let tail = dir.join(Self::tail_name(manifest.total));
        if total.is_none() && !tail.exists() && dir.join("tail.safetensors").exists() {
            // a replay saved before tails were named by their position
            files.push(dir.join("tail.safetensors"));
        } else {
            files.push(tail);
        }
        for path in files {
            replay.push_file(&path, layout)?;
        }
        if replay.total != manifest.total {
            return Err(Error::corrupt(
                &mpath,
                format!(
                    "chunks hold {} steps, the position to load is {}",
                    replay.total, manifest.total
                ),
            ));
        }
        replay.saved_chunks = complete;
        Ok(replay)
    }

    fn push_file(&mut self, path: &Path, layout: StepLayout) -> Result<()> {
        let bytes = read(path)?;
        let st = safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| Error::corrupt(path, e.to_string()))?;
        let (info, meta) = crate::checksum::read(path, &bytes)?;
        let first_row: u64 = match &info {
            Some(info) => {
                if info.format != FORMAT {
                    return Err(Error::corrupt(
                        path,
                        format!(
                            "replay chunk format {}; this build reads format {FORMAT}",
                            info.format
                        ),
                    ));
                }
                crate::checksum::verify(path, &st, info)?;
                info.first_row
            }
            None => meta.get("first_row").and_then(|s| s.parse().ok()),
        }
        .ok_or_else(|| Error::corrupt(path, "no first_row metadata"))?;
        if first_row > self.total {
            return Err(Error::corrupt(
                path,
                format!("starts at row {first_row}, expected {}", self.total),
            ));
        }
        let get = |name: &str| {
            st.tensor(name)
                .map_err(|e| Error::corrupt(path, format!("tensor `{name}`: {e}")))
        };
        let f32s = |b: &[u8]| {
            b.chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect::<Vec<f32>>()
        };
        let rewards = f32s(get("rewards")?.data());
        let rows = rewards.len();
        let states = f32s(get("states")?.data());
        let actions = f32s(get("actions")?.data());
        let features = f32s(get("features")?.data());
        let pixels = get("pixels")?.data().to_vec();
        let first = get("first")?.data().to_vec();
        let terminal = get("terminal")?.data().to_vec();
        let tasks: Vec<u32> = get("tasks")?
            .data()
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        let px = layout.pixels.map_or(0, |p| p.len());
        if states.len() != rows * layout.state_dim
            || actions.len() != rows * layout.action_dim
            || features.len() != rows * layout.feature_dim
            || pixels.len() != rows * px
            || first.len() != rows
            || terminal.len() != rows
            || tasks.len() != rows
        {
            return Err(Error::corrupt(
                path,
                "column lengths disagree with the layout",
            ));
        }
        let skip = (self.total - first_row) as usize;
        for r in skip..rows {
            let slice = |v: &[f32], n: usize| (n > 0).then(|| v[r * n..(r + 1) * n].to_vec());
            let (s, a, f) = (
                slice(&states, layout.state_dim),
                slice(&actions, layout.action_dim),
                slice(&features, layout.feature_dim),
            );
            self.push(&StepRecord {
                state: s.as_deref(),
                pixels: (px > 0).then(|| &pixels[r * px..(r + 1) * px]),
                action: a.as_deref().unwrap_or(&[]),
                reward: rewards[r],
                is_first: first[r] != 0,
                is_terminal: terminal[r] != 0,
                task: tasks[r],
                features: f.as_deref(),
            })?;
        }
        Ok(())
    }
}
