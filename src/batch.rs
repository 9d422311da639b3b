//! From replay batches and env observations to the tensors the world model and grounders read.

use candle_core::{DType, Device, Tensor};
use girl_rssm::{Observations, SequenceBatch};
use girl_traits::{
    Error as TraitsError, Grounder, GrounderInput, ObsBatch, Observation, PixelSpace,
};

use crate::replay::{Batch, StepLayout};
use crate::Result;

/// `u8` HWC frames `[B, T, H, W, C]` as `f32` `[B, T, C, H, W]` in `[0, 1]`.
fn frames(
    bytes: Vec<u8>,
    (b, t): (usize, usize),
    p: PixelSpace,
    device: &Device,
) -> Result<Tensor> {
    Ok(
        Tensor::from_vec(bytes, (b, t, p.height, p.width, p.channels), device)?
            .permute((0, 1, 4, 2, 3))?
            .to_dtype(DType::F32)?
            .affine(1.0 / 255.0, 0.0)?
            .contiguous()?,
    )
}

/// Observations `[B, T, ...]` of a replay batch: states as `f32`, pixels `[B, T, C, H, W]` in `[0, 1]`.
pub fn observations(b: &Batch, layout: &StepLayout, device: &Device) -> Result<Observations> {
    let (bs, t) = (b.batch, b.seq);
    let state = (layout.state_dim > 0)
        .then(|| Tensor::from_vec(b.states.clone(), (bs, t, layout.state_dim), device))
        .transpose()?;
    let pixels = layout
        .pixels
        .map(|p| frames(b.pixels.clone(), (bs, t), p, device))
        .transpose()?;
    Ok(Observations { state, pixels })
}

/// Windows of the last `w` states ending at every position of every sequence, `[B·T, w, d_s]`,
/// with the mask `[B·T, w]` that is 0 before an episode start: a window is never filled with
/// another episode's states. Before a sequence's first step a window reads the batch's history
/// rows ([`Batch::history_states`], sampled with [`crate::replay::Replay::sample_with_history`]),
/// so that with `history ≥ w − 1` every position sees the past it sees while acting; without
/// history the window stops at the sequence start.
pub fn state_windows(
    b: &Batch,
    layout: &StepLayout,
    w: usize,
    device: &Device,
) -> Result<(Tensor, Tensor)> {
    let d = layout.state_dim;
    if d == 0 {
        return Err(TraitsError::invalid(
            "grounder input",
            "a state-window grounder needs state observations",
        )
        .into());
    }
    let (bs, t, hist) = (b.batch, b.seq, b.history);
    if b.history_states.len() != bs * hist * d || b.history_mask.len() != bs * hist {
        return Err(TraitsError::shape(
            "batch history (states, mask)",
            (bs * hist * d, bs * hist),
            (b.history_states.len(), b.history_mask.len()),
        )
        .into());
    }
    let mut win = vec![0f32; bs * t * w * d];
    let mut mask = vec![0f32; bs * t * w];
    for s in 0..bs {
        for i in 0..t {
            let pos = s * t + i;
            for k in 0..w {
                let slot = (pos * w + w - 1 - k) * d;
                if k <= i {
                    // inside the sequence
                    let src = s * t + i - k;
                    win[slot..slot + d].copy_from_slice(&b.states[src * d..(src + 1) * d]);
                    mask[pos * w + w - 1 - k] = 1.0;
                    // an episode start ends the window; the sequence's first step is marked
                    // is_first for the model, and the history mask says whether its episode
                    // goes on before it
                    if k < i && b.is_first[src] > 0.5 || k == i && hist == 0 {
                        break;
                    }
                } else {
                    let back = k - i; // 1 = the row just before the sequence
                    if back > hist || b.history_mask[s * hist + hist - back] < 0.5 {
                        break;
                    }
                    let src = s * hist + hist - back;
                    win[slot..slot + d].copy_from_slice(&b.history_states[src * d..(src + 1) * d]);
                    mask[pos * w + w - 1 - k] = 1.0;
                }
            }
        }
    }
    Ok((
        Tensor::from_vec(win, (bs * t, w, d), device)?,
        Tensor::from_vec(mask, (bs * t, w), device)?,
    ))
}

/// `[B, T, ...]` as `[B·T, ...]` (the positions of a batch as one axis).
pub fn flat_positions(t: Option<&Tensor>) -> Result<Option<Tensor>> {
    Ok(match t {
        Some(t) => {
            let mut dims = vec![t.dim(0)? * t.dim(1)?];
            dims.extend_from_slice(&t.dims()[2..]);
            Some(t.reshape(dims)?)
        }
        None => None,
    })
}

/// The grounder's input for a replay batch, flattened to `N = B·T` positions (with the state
/// windows a window grounder reads, and the cached features of a frozen backbone when the
/// replay stores them).
pub fn grounder_batch(
    grounder: &dyn Grounder,
    b: &Batch,
    obs: &Observations,
    layout: &StepLayout,
    device: &Device,
) -> Result<ObsBatch> {
    let n = b.batch * b.seq;
    let mut batch = ObsBatch {
        pixels: flat_positions(obs.pixels.as_ref())?,
        state: flat_positions(obs.state.as_ref())?,
        ..Default::default()
    };
    if let GrounderInput::StateWindow { window } = grounder.input() {
        let (w, m) = state_windows(b, layout, window, device)?;
        batch.window = Some(w);
        batch.window_mask = Some(m);
    }
    let cached = grounder.cache().map(|c| c.feature_dim());
    if layout.feature_dim > 0 && cached == Some(layout.feature_dim) {
        batch.features = Some(Tensor::from_vec(
            b.features.clone(),
            (n, layout.feature_dim),
            device,
        )?);
    }
    if matches!(grounder.input(), GrounderInput::Pixels) && batch.pixels.is_none() {
        return Err(TraitsError::invalid(
            "grounder input",
            "this grounder reads pixels; the env gives none",
        )
        .into());
    }
    Ok(batch)
}

/// The grounding `c_t` `[B, T, d_g]` for a replay batch, in the graph of the grounder's
/// trainable variables.
pub fn ground(
    grounder: &dyn Grounder,
    b: &Batch,
    obs: &Observations,
    layout: &StepLayout,
    device: &Device,
) -> Result<Tensor> {
    let input = grounder_batch(grounder, b, obs, layout, device)?;
    Ok(grounder
        .ground(&input)?
        .reshape((b.batch, b.seq, grounder.dim()))?)
}

/// A [`SequenceBatch`] for the world model.
pub fn sequence_batch(
    b: &Batch,
    layout: &StepLayout,
    obs: Observations,
    grounding: Tensor,
    multitask: bool,
    device: &Device,
) -> Result<SequenceBatch> {
    let (bs, t) = (b.batch, b.seq);
    Ok(SequenceBatch {
        obs,
        actions: Tensor::from_vec(b.actions.clone(), (bs, t, layout.action_dim), device)?,
        rewards: Tensor::from_vec(b.rewards.clone(), (bs, t), device)?,
        is_first: Tensor::from_vec(b.is_first.clone(), (bs, t), device)?,
        terminal: Tensor::from_vec(b.is_terminal.clone(), (bs, t), device)?,
        grounding,
        tasks: multitask.then(|| (0..bs).map(|s| b.tasks[s * t] as usize).collect()),
    })
}

/// One env observation as a `[1, 1, ...]` [`Observations`] (for acting).
pub fn single(obs: &Observation, layout: &StepLayout, device: &Device) -> Result<Observations> {
    let state = match (&obs.state, layout.state_dim) {
        (Some(s), d) if d > 0 => Some(Tensor::from_vec(s.clone(), (1, 1, d), device)?),
        _ => None,
    };
    let pixels = match (&obs.pixels, layout.pixels) {
        (Some(img), Some(p)) => Some(frames(img.data.clone(), (1, 1), p, device)?),
        _ => None,
    };
    Ok(Observations { state, pixels })
}
