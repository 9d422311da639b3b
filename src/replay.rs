//! The replay: a ring of steps stored column by column, sampled as B × T windows, persisted to
//! disk in chunks.
//!
//! Row `g` (the g-th step ever pushed) holds the observation `o_t`, the action `a_{t−1}` that
//! led to it (zeros at an episode start), the reward `r_t` that came with it, `is_first_t`,
//! `is_terminal_t`, the task index, and optionally cached grounding features `Φ(o_t)` of a
//! frozen backbone. Row `g` lives at slot `g mod capacity`, so a replay rebuilt from its chunks
//! is slot-for-slot the one that was saved and a resumed run samples exactly the same windows.
//!
//! Sampling draws window starts uniformly over the stored rows, in O(B·T) whatever the capacity.
//! Windows may span an episode boundary: the boundary's `is_first` flag tells the world model to
//! reset its state there; and the first row of every window is marked `is_first`, since the
//! model starts each window from a zero state.

use girl_traits::{Error as TraitsError, PixelSpace};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

mod disk;

/// What one stored step contains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct StepLayout {
    /// State-vector length (0: no states).
    pub state_dim: usize,
    /// Frame shape, when pixels are stored (as `u8`).
    pub pixels: Option<PixelSpace>,
    /// Action length.
    pub action_dim: usize,
    /// Cached feature length (0: none).
    pub feature_dim: usize,
}

impl StepLayout {
    /// Bytes one step takes in memory.
    pub fn bytes_per_step(&self) -> u64 {
        let floats = self.state_dim + self.action_dim + self.feature_dim + 1; // + reward
        let pixels = self.pixels.map_or(0, |p| p.len());
        (4 * floats + pixels + 2 + 4) as u64 // + first, terminal flags, task index
    }
}

/// Replay settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplayConfig {
    /// Steps kept (the paper: 2·10⁶).
    pub capacity: usize,
    /// Steps per file on disk.
    pub chunk_steps: usize,
    /// Memory the replay may use, in bytes; `None`: 80 % of the memory available now.
    pub memory_budget: Option<u64>,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            capacity: 2_000_000,
            chunk_steps: 4096,
            memory_budget: None,
        }
    }
}

/// One step to store.
#[derive(Clone, Copy, Debug)]
pub struct StepRecord<'a> {
    /// `o_t`'s state vector.
    pub state: Option<&'a [f32]>,
    /// `o_t`'s frame, HWC bytes.
    pub pixels: Option<&'a [u8]>,
    /// `a_{t−1}` (zeros at an episode start).
    pub action: &'a [f32],
    /// `r_t`.
    pub reward: f32,
    /// Whether `o_t` starts an episode.
    pub is_first: bool,
    /// Whether `o_t` is terminal (not merely truncated).
    pub is_terminal: bool,
    /// Task index (0 in single-task runs).
    pub task: u32,
    /// Cached features of `o_t`.
    pub features: Option<&'a [f32]>,
}

/// Per-dimension sums `(Σx, Σx², n)` of stored states ([`Replay::state_sums`]).
pub type StateSums = (Vec<f64>, Vec<f64>, u64);

/// A sampled batch of B windows of T steps, each field row-major `[B, T, ...]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    /// B.
    pub batch: usize,
    /// T.
    pub seq: usize,
    /// `[B, T, state_dim]`.
    pub states: Vec<f32>,
    /// `[B, T, H, W, C]`.
    pub pixels: Vec<u8>,
    /// `[B, T, action_dim]`.
    pub actions: Vec<f32>,
    /// `[B, T]`.
    pub rewards: Vec<f32>,
    /// `[B, T]`, 1 where the model must reset (episode starts and each window's first step).
    pub is_first: Vec<f32>,
    /// `[B, T]`.
    pub is_terminal: Vec<f32>,
    /// `[B, T]`.
    pub tasks: Vec<u32>,
    /// `[B, T, feature_dim]`.
    pub features: Vec<f32>,
    /// Rows of context before each window ([`Replay::sample_with_history`]; 0 from
    /// [`Replay::sample`]).
    pub history: usize,
    /// The states of those rows `[B, history, state_dim]`, oldest first: the past a window
    /// grounder (the MSAE) reads at the window's first positions.
    pub history_states: Vec<f32>,
    /// `[B, history]`: 1 where the row is stored and belongs to the episode of the window's
    /// first step (no episode start between it and the window), 0 otherwise.
    pub history_mask: Vec<f32>,
}

impl Batch {
    /// Stacks batches of equal sequence length along the batch dimension.
    pub fn concat(parts: Vec<Batch>) -> Result<Batch> {
        let mut it = parts.into_iter();
        let mut out = it
            .next()
            .ok_or_else(|| TraitsError::invalid("Batch::concat", "no batches"))?;
        for b in it {
            if b.seq != out.seq {
                return Err(TraitsError::shape("batch sequence length", out.seq, b.seq).into());
            }
            if b.history != out.history {
                return Err(
                    TraitsError::shape("batch history length", out.history, b.history).into(),
                );
            }
            out.batch += b.batch;
            out.states.extend(b.states);
            out.pixels.extend(b.pixels);
            out.actions.extend(b.actions);
            out.rewards.extend(b.rewards);
            out.is_first.extend(b.is_first);
            out.is_terminal.extend(b.is_terminal);
            out.tasks.extend(b.tasks);
            out.features.extend(b.features);
            out.history_states.extend(b.history_states);
            out.history_mask.extend(b.history_mask);
        }
        Ok(out)
    }
}

#[derive(Clone, Debug, Default, PartialEq)]
struct Columns {
    states: Vec<f32>,
    pixels: Vec<u8>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    first: Vec<u8>,
    terminal: Vec<u8>,
    tasks: Vec<u32>,
    features: Vec<f32>,
}

/// The replay buffer.
#[derive(Clone, Debug, PartialEq)]
pub struct Replay {
    layout: StepLayout,
    config: ReplayConfig,
    cols: Columns,
    total: u64,
    saved_chunks: u64,
    /// Which features the `features` column holds ([`girl_traits::FeatureCache::generation`]):
    /// 0 for a new or loaded replay, whatever the rows on disk hold.
    feature_generation: u64,
}

/// `MemAvailable` of `/proc/meminfo` in bytes (Linux; `None` elsewhere).
pub(crate) fn available_memory() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

impl Replay {
    /// An empty replay, after checking that a full one fits the memory budget.
    pub fn new(layout: StepLayout, config: ReplayConfig) -> Result<Self> {
        if config.capacity == 0 || config.chunk_steps == 0 {
            return Err(TraitsError::invalid(
                "replay",
                "capacity and chunk_steps must be positive",
            )
            .into());
        }
        if layout.action_dim == 0 {
            return Err(
                TraitsError::invalid("replay layout", "action_dim must be positive").into(),
            );
        }
        let per = layout.bytes_per_step();
        let need = per * config.capacity as u64;
        if let Some(budget) = config
            .memory_budget
            .or_else(|| available_memory().map(|m| m / 10 * 8))
        {
            if need > budget {
                return Err(Error::ReplayTooLarge {
                    capacity: config.capacity,
                    need,
                    budget,
                    fits: budget / per,
                });
            }
        }
        Ok(Self {
            layout,
            config,
            cols: Columns::default(),
            total: 0,
            saved_chunks: 0,
            feature_generation: 0,
        })
    }

    /// Which generation of cached features the rows are taken to hold (0 for a new or loaded
    /// replay; [`Replay::refresh_features`] sets it).
    pub fn feature_generation(&self) -> u64 {
        self.feature_generation
    }

    /// Recomputes the cached features of every stored row, oldest first, in runs of at most
    /// `chunk` consecutive rows: `features` gets each run as a batch of one sequence (raw rows,
    /// first row not marked) and returns its `rows × feature_dim` features. Then the replay
    /// holds `generation`. Used when the cached function changes (a distilling grounder that
    /// retired its teacher); rows pushed later carry the new features already. The chunks on
    /// disk keep what they were written with: a loaded replay is refreshed again.
    pub fn refresh_features(
        &mut self,
        generation: u64,
        chunk: usize,
        mut features: impl FnMut(&Batch) -> Result<Vec<f32>>,
    ) -> Result<()> {
        let fd = self.layout.feature_dim;
        if fd == 0 || chunk == 0 {
            return Err(TraitsError::invalid(
                "replay feature refresh",
                "needs a feature column and a positive chunk",
            )
            .into());
        }
        let cap = self.config.capacity as u64;
        let mut row = self.total - self.len() as u64;
        while row < self.total {
            let rows = (self.total - row).min(chunk as u64) as usize;
            let b = self.gather(&[row], rows, false);
            let f = features(&b)?;
            if f.len() != rows * fd {
                return Err(TraitsError::shape("refreshed features", rows * fd, f.len()).into());
            }
            if let Some(v) = f.iter().find(|v| !v.is_finite()) {
                return Err(TraitsError::NonFinite {
                    what: format!("refreshed features of replay row {row}"),
                    value: f64::from(*v),
                }
                .into());
            }
            for (k, src) in f.chunks_exact(fd).enumerate() {
                let s = ((row + k as u64) % cap) as usize;
                self.cols.features[s * fd..(s + 1) * fd].copy_from_slice(src);
            }
            row += rows as u64;
        }
        self.feature_generation = generation;
        Ok(())
    }

    /// The step layout.
    pub fn layout(&self) -> &StepLayout {
        &self.layout
    }

    /// Steps stored now (at most the capacity).
    pub fn len(&self) -> usize {
        self.total.min(self.config.capacity as u64) as usize
    }

    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.total == 0
    }

    /// Steps pushed since the replay began (including overwritten ones).
    pub fn total(&self) -> u64 {
        self.total
    }

    /// Per-dimension sums `(Σx, Σx², n)` of the stored state observations (for the agent's
    /// state normaliser); empty sums when the layout has no state.
    pub fn state_sums(&self) -> StateSums {
        self.state_sums_where(|_| true)
    }

    /// The state observations of the newest `n` stored rows (at most [`Replay::len`]), oldest
    /// first, `[n, state_dim]` (raw, as pushed); empty when the layout has no state.
    pub fn recent_states(&self, n: usize) -> Vec<f32> {
        let d = self.layout.state_dim;
        if d == 0 {
            return Vec::new();
        }
        let n = n.min(self.len()) as u64;
        let cap = self.config.capacity as u64;
        let mut out = Vec::with_capacity(n as usize * d);
        for row in self.total - n..self.total {
            let s = (row % cap) as usize;
            out.extend_from_slice(&self.cols.states[s * d..(s + 1) * d]);
        }
        out
    }

    /// [`Replay::state_sums`] over the stored episode starts only (rows with `is_first`): the
    /// environment's reset distribution, which no policy moves.
    pub fn start_state_sums(&self) -> StateSums {
        self.state_sums_where(|slot| self.cols.first[slot] != 0)
    }

    /// [`Replay::state_sums`] over the stored rows whose slot `keep` accepts.
    fn state_sums_where(&self, keep: impl Fn(usize) -> bool) -> StateSums {
        let d = self.layout.state_dim;
        let (mut s, mut s2) = (vec![0f64; d], vec![0f64; d]);
        if d == 0 {
            return (s, s2, 0);
        }
        let mut n = 0u64;
        for (slot, row) in self.cols.states.chunks_exact(d).enumerate() {
            if !keep(slot) {
                continue;
            }
            n += 1;
            for (i, &x) in row.iter().enumerate() {
                s[i] += f64::from(x);
                s2[i] += f64::from(x) * f64::from(x);
            }
        }
        (s, s2, n)
    }

    /// The stored state observations cut into episodes at their first steps, oldest first (the
    /// oldest episode may begin mid-way once the ring has wrapped); empty without a state.
    pub fn state_episodes(&self) -> Vec<Vec<Vec<f32>>> {
        let d = self.layout.state_dim;
        let mut episodes: Vec<Vec<Vec<f32>>> = Vec::new();
        if d == 0 {
            return episodes;
        }
        let cap = self.config.capacity as u64;
        for g in self.total - self.len() as u64..self.total {
            let slot = (g % cap) as usize;
            if self.cols.first[slot] == 1 || episodes.is_empty() {
                episodes.push(Vec::new());
            }
            if let Some(ep) = episodes.last_mut() {
                ep.push(self.cols.states[slot * d..(slot + 1) * d].to_vec());
            }
        }
        episodes
    }

    /// Appends one step, overwriting the oldest when full. Shapes and finiteness are checked.
    pub fn push(&mut self, rec: &StepRecord<'_>) -> Result<()> {
        let l = self.layout;
        let check = |what: &str, got: Option<usize>, want: usize| -> Result<()> {
            let got = got.unwrap_or(0);
            if got != want {
                return Err(TraitsError::shape(format!("replay {what}"), want, got).into());
            }
            Ok(())
        };
        check("state", rec.state.map(<[f32]>::len), l.state_dim)?;
        check(
            "pixels",
            rec.pixels.map(<[u8]>::len),
            l.pixels.map_or(0, |p| p.len()),
        )?;
        check("action", Some(rec.action.len()), l.action_dim)?;
        check("features", rec.features.map(<[f32]>::len), l.feature_dim)?;
        let floats = rec
            .state
            .unwrap_or(&[])
            .iter()
            .chain(rec.action)
            .chain(rec.features.unwrap_or(&[]));
        if let Some(v) = floats
            .chain(std::iter::once(&rec.reward))
            .find(|v| !v.is_finite())
        {
            return Err(TraitsError::NonFinite {
                what: format!("replay step {}", self.total),
                value: f64::from(*v),
            }
            .into());
        }
        let slot = (self.total % self.config.capacity as u64) as usize;
        let c = &mut self.cols;
        if slot == c.rewards.len() {
            c.states.extend_from_slice(rec.state.unwrap_or(&[]));
            c.pixels.extend_from_slice(rec.pixels.unwrap_or(&[]));
            c.actions.extend_from_slice(rec.action);
            c.rewards.push(rec.reward);
            c.first.push(u8::from(rec.is_first));
            c.terminal.push(u8::from(rec.is_terminal));
            c.tasks.push(rec.task);
            c.features.extend_from_slice(rec.features.unwrap_or(&[]));
        } else {
            let put = |dst: &mut [f32], src: Option<&[f32]>, n: usize| {
                if n > 0 {
                    dst[slot * n..(slot + 1) * n].copy_from_slice(src.unwrap_or(&[]));
                }
            };
            put(&mut c.states, rec.state, l.state_dim);
            put(&mut c.actions, Some(rec.action), l.action_dim);
            put(&mut c.features, rec.features, l.feature_dim);
            if let (Some(p), Some(px)) = (l.pixels, rec.pixels) {
                c.pixels[slot * p.len()..(slot + 1) * p.len()].copy_from_slice(px);
            }
            c.rewards[slot] = rec.reward;
            c.first[slot] = u8::from(rec.is_first);
            c.terminal[slot] = u8::from(rec.is_terminal);
            c.tasks[slot] = rec.task;
        }
        self.total += 1;
        Ok(())
    }

    /// B windows of T consecutive steps with uniformly drawn starts.
    pub fn sample(&self, batch: usize, seq: usize, rng: &mut impl Rng) -> Result<Batch> {
        self.sample_with_history(batch, seq, 0, rng)
    }

    /// [`Replay::sample`] with the states of the `history` rows before each window and their
    /// mask ([`Batch::history_states`], [`Batch::history_mask`]), so that a window grounder
    /// sees at a window's first positions the same past it sees while acting. The windows are
    /// the ones [`Replay::sample`] draws from the same generator.
    pub fn sample_with_history(
        &self,
        batch: usize,
        seq: usize,
        history: usize,
        rng: &mut impl Rng,
    ) -> Result<Batch> {
        if batch == 0 || seq == 0 {
            return Err(TraitsError::invalid(
                "replay sample",
                "batch and sequence length must be positive",
            )
            .into());
        }
        let len = self.len();
        if len < seq {
            return Err(Error::NotEnoughData { len, need: seq });
        }
        let oldest = self.total - len as u64;
        let span = (len - seq + 1) as u64;
        let starts: Vec<u64> = (0..batch)
            .map(|_| oldest + rng.random_range(0..span))
            .collect();
        let mut out = self.gather(&starts, seq, true);
        self.add_history(&mut out, &starts, history);
        Ok(out)
    }

    /// Fills the history fields of a batch gathered at `starts`: walking back from each
    /// start, a row counts while it is stored (not older than the oldest row) and no episode
    /// starts after it (the start row's own flag included).
    fn add_history(&self, out: &mut Batch, starts: &[u64], history: usize) {
        let d = self.layout.state_dim;
        out.history = history;
        out.history_states = vec![0.0; starts.len() * history * d];
        out.history_mask = vec![0.0; starts.len() * history];
        if history == 0 {
            return;
        }
        let cap = self.config.capacity as u64;
        let oldest = self.total - self.len() as u64;
        for (b, &start) in starts.iter().enumerate() {
            let mut row = start;
            for k in 1..=history {
                // `row` is the newest row already in the episode; stop at its episode start
                if self.cols.first[(row % cap) as usize] != 0 || row == oldest {
                    break;
                }
                row -= 1;
                let s = (row % cap) as usize;
                let slot = b * history + history - k;
                out.history_states[slot * d..(slot + 1) * d]
                    .copy_from_slice(&self.cols.states[s * d..(s + 1) * d]);
                out.history_mask[slot] = 1.0;
            }
        }
    }

    /// One window of `seq` rows starting `offset` rows after the oldest stored row, as a batch
    /// of one (its first row marked `is_first`).
    pub fn window(&self, offset: usize, seq: usize) -> Result<Batch> {
        let len = self.len();
        if seq == 0 || offset + seq > len {
            return Err(Error::NotEnoughData {
                len,
                need: offset + seq,
            });
        }
        let start = self.total - len as u64 + offset as u64;
        Ok(self.gather(&[start], seq, true))
    }

    fn gather(&self, starts: &[u64], seq: usize, mark_start: bool) -> Batch {
        let l = self.layout;
        let px = l.pixels.map_or(0, |p| p.len());
        let n = starts.len() * seq;
        let mut out = Batch {
            batch: starts.len(),
            seq,
            states: Vec::with_capacity(n * l.state_dim),
            pixels: Vec::with_capacity(n * px),
            actions: Vec::with_capacity(n * l.action_dim),
            rewards: Vec::with_capacity(n),
            is_first: Vec::with_capacity(n),
            is_terminal: Vec::with_capacity(n),
            tasks: Vec::with_capacity(n),
            features: Vec::with_capacity(n * l.feature_dim),
            history: 0,
            history_states: Vec::new(),
            history_mask: Vec::new(),
        };
        let cap = self.config.capacity as u64;
        let c = &self.cols;
        for &start in starts {
            for t in 0..seq as u64 {
                let s = ((start + t) % cap) as usize;
                out.states
                    .extend_from_slice(&c.states[s * l.state_dim..(s + 1) * l.state_dim]);
                out.pixels
                    .extend_from_slice(&c.pixels[s * px..(s + 1) * px]);
                out.actions
                    .extend_from_slice(&c.actions[s * l.action_dim..(s + 1) * l.action_dim]);
                out.features
                    .extend_from_slice(&c.features[s * l.feature_dim..(s + 1) * l.feature_dim]);
                out.rewards.push(c.rewards[s]);
                let first = (t == 0 && mark_start) || c.first[s] != 0;
                out.is_first.push(f32::from(u8::from(first)));
                out.is_terminal.push(f32::from(c.terminal[s]));
                out.tasks.push(c.tasks[s]);
            }
        }
        out
    }
}
