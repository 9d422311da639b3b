//! The run directory's files: replay rows from episode steps, and `metrics.jsonl`, one JSON
//! line per event (appended; cut back to a checkpoint's step on resume).

use std::io::Write;
use std::path::Path;

use girl_traits::Metrics;

use crate::agent::Agent;
use crate::episode::Transition;

use crate::fsio::atomic_write;
use crate::replay::{Replay, StepRecord};
use crate::{Error, Result};

/// Appends one `{"kind": kind, "metrics": m}` line to the metrics file at `path`.
pub(super) fn append_metrics(path: &Path, kind: &str, m: &Metrics) -> Result<()> {
    let line = serde_json::json!({ "kind": kind, "metrics": m });
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| Error::io(path, e))?;
    writeln!(f, "{line}").map_err(|e| Error::io(path, e))?;
    Ok(())
}

/// Stores one step of an episode in `replay` as `task`'s, with the grounder's cached features
/// of its observation when the replay keeps them ([`Agent::replay_features`]).
pub(super) fn store(
    agent: &Agent,
    replay: &mut Replay,
    task: usize,
    t: &Transition<'_>,
) -> Result<()> {
    let features = agent.replay_features(t.obs)?;
    replay.push(&StepRecord {
        state: t.obs.state.as_deref(),
        pixels: t.obs.pixels.as_ref().map(|p| p.data.as_slice()),
        action: t.action,
        reward: t.reward as f32,
        is_first: t.first,
        is_terminal: t.terminal,
        task: task as u32,
        features: features.as_deref(),
    })
}

/// Drops metric lines logged after `env_step` (they are replayed by the resumed run).
pub(super) fn truncate_metrics(path: &Path, env_step: u64) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(());
    };
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .and_then(|v| v["metrics"]["env_step"].as_f64())
                .is_some_and(|s| s <= env_step as f64)
        })
        .collect();
    let mut out = kept.join("\n");
    if !out.is_empty() {
        out.push('\n');
    }
    atomic_write(path, out.as_bytes())
}

/// Moves a `metrics.jsonl` that no checkpoint accounts for aside, to the first free
/// `metrics.jsonl.N` (N = 1, 2, …), so that a fresh start never appends to another run's lines.
pub(super) fn rotate_metrics(path: &Path) -> Result<()> {
    if !path.exists() {
        return Ok(());
    }
    let name = path
        .file_name()
        .map_or_else(Default::default, |n| n.to_string_lossy().to_string());
    let aside = (1..)
        .map(|n| path.with_file_name(format!("{name}.{n}")))
        .find(|p| !p.exists())
        .unwrap_or_else(|| path.with_file_name(format!("{name}.old")));
    eprintln!(
        "note: {} holds lines of a run that stopped before its first checkpoint; moved to {}",
        path.display(),
        aside.display()
    );
    std::fs::rename(path, &aside).map_err(|e| Error::io(path, e))
}
