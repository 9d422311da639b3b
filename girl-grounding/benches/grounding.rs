//! `cargo bench -p girl-grounding`: DINOv2-B/14 forward throughput in candle and (in the same
//! run, when a Python with torch + transformers is found) in PyTorch, and the distillation
//! student's speed-up over the teacher.
//!
//! Environment: `GIRL_BENCH_BATCH` (50), `GIRL_BENCH_REPS` (3), `GIRL_TORCH_PYTHON` (the Python
//! to run `scripts/bench_dinov2_torch.py` with; default `/work/main/.venv-torch/bin/python` or
//! `.venv-torch/bin/python` at the workspace root), `GIRL_BENCH_NO_TORCH=1` to skip PyTorch.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use candle_core::{DType, Device};
use girl_grounding::{Dinov2Backbone, Dinov2Config, Preprocess, StudentCnn, StudentConfig};
use girl_traits::Noise;

fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Seconds per call of `f`, after one warm-up call, averaged over `reps`.
fn time(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    let t = Instant::now();
    for _ in 0..reps {
        f();
    }
    t.elapsed().as_secs_f64() / reps as f64
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// One run of `scripts/bench_dinov2_torch.py`: `(model side, images/s, version info)` per side.
fn torch_rates(py: &Path, batch: usize, sides: &[usize], reps: usize) -> Vec<(usize, f64, String)> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/bench_dinov2_torch.py");
    let sizes = sides
        .iter()
        .map(|s| s.to_string())
        .collect::<Vec<_>>()
        .join(",");
    let out = Command::new(py)
        .arg(&script)
        .args([
            "--batch",
            &batch.to_string(),
            "--sizes",
            &sizes,
            "--reps",
            &reps.to_string(),
        ])
        .output();
    match out {
        Ok(o) if o.status.success() => String::from_utf8_lossy(&o.stdout)
            .lines()
            .filter_map(|line| serde_json::from_str::<serde_json::Value>(line).ok())
            .map(|v| {
                (
                    v["size"].as_u64().unwrap_or(0) as usize,
                    v["images_per_s"].as_f64().unwrap_or(f64::NAN),
                    format!("torch {}, {} threads", v["torch"], v["threads"]),
                )
            })
            .collect(),
        Ok(o) => {
            println!(
                "pytorch: failed: {}",
                String::from_utf8_lossy(&o.stderr)
                    .lines()
                    .last()
                    .unwrap_or("")
            );
            Vec::new()
        }
        Err(e) => {
            println!("pytorch: could not run {}: {e}", py.display());
            Vec::new()
        }
    }
}

fn torch_python() -> Option<PathBuf> {
    if std::env::var("GIRL_BENCH_NO_TORCH").is_ok() {
        return None;
    }
    if let Ok(p) = std::env::var("GIRL_TORCH_PYTHON") {
        return Some(PathBuf::from(p));
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    [
        root.join(".venv-torch/bin/python"),
        PathBuf::from("/work/main/.venv-torch/bin/python"),
    ]
    .into_iter()
    .find(|p| p.is_file())
}

fn main() -> anyhow::Result<()> {
    girl_nn::runtime::configure()?;
    let batch = env_usize("GIRL_BENCH_BATCH", 50);
    let reps = env_usize("GIRL_BENCH_REPS", 3);
    let dev = Device::Cpu;
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "girl-grounding bench: batch {batch}, {reps} reps, {} CPU threads, loadavg {}",
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1),
        load.trim()
    );

    let backbone = Dinov2Backbone::random(Dinov2Config::base(), &mut Noise::new(0), &dev)?;
    let pre = Preprocess::default();
    // 224×224 frames stay 224 (16×16 patches); 64×64 frames are resized to 70×70 (5×5).
    let inputs: Vec<usize> = match std::env::var("GIRL_BENCH_INPUTS") {
        Ok(s) => s.split(',').filter_map(|x| x.trim().parse().ok()).collect(),
        Err(_) => vec![224, 64],
    };
    // Rounds alternate candle and PyTorch so that both see the same machine load; the ratio
    // reported is the median of the per-round ratios.
    let rounds = env_usize("GIRL_BENCH_ROUNDS", 3);
    let python = torch_python();
    let mut rates: Vec<(usize, usize, Vec<f64>, Vec<f64>)> = Vec::new();
    for round in 0..rounds {
        for &input in &inputs {
            let frames = Noise::new(1).rand((batch, 3, input, input), DType::F32, &dev)?;
            let x = pre.apply(&frames, 14)?;
            let side = x.dim(2)?;
            let s = time(reps, || {
                backbone.cls(&x).expect("forward");
            });
            let sp = time(reps, || {
                pre.apply(&frames, 14).expect("preprocess");
            });
            println!("[round {round}] candle  DINOv2-B/14 input {input}×{input} (model {side}×{side}): {:8.2} images/s ({s:.3} s/batch; preprocessing {:.4} s/batch)", batch as f64 / s, sp);
            match rates.iter_mut().find(|r| r.0 == input) {
                Some(r) => r.2.push(batch as f64 / s),
                None => rates.push((input, side, vec![batch as f64 / s], Vec::new())),
            }
        }
        if let Some(py) = &python {
            let sides: Vec<usize> = rates.iter().map(|r| r.1).collect();
            for (side, rate, info) in torch_rates(py, batch, &sides, reps) {
                println!("[round {round}] pytorch DINOv2-B/14 model {side}×{side}: {rate:8.2} images/s ({info})");
                if let Some(r) = rates.iter_mut().find(|r| r.1 == side) {
                    r.3.push(rate);
                }
            }
        }
    }
    for (input, side, ours, theirs) in &rates {
        let ratios: Vec<f64> = ours.iter().zip(theirs).map(|(a, b)| a / b).collect();
        if ratios.is_empty() {
            println!("summary {input}×{input} (model {side}×{side}): candle {:.2} images/s (median of {}); pytorch: not run", median(ours), ours.len());
        } else {
            println!(
                "summary {input}×{input} (model {side}×{side}): candle {:.2}, pytorch {:.2} images/s (medians of {} rounds); candle/pytorch = {:.2} (median of the per-round ratios {:?}); load {}",
                median(ours),
                median(theirs),
                ours.len(),
                median(&ratios),
                ratios.iter().map(|r| (r * 100.0).round() / 100.0).collect::<Vec<_>>(),
                std::fs::read_to_string("/proc/loadavg").unwrap_or_default().trim()
            );
        }
    }
    if python.is_none() {
        println!("pytorch: skipped (no Python with torch found; set GIRL_TORCH_PYTHON)");
    }

    // Student vs teacher at 64×64 (the teacher includes its preprocessing here).
    let frames = Noise::new(2).rand((batch, 3, 64, 64), DType::F32, &dev)?;
    let student = StudentCnn::new(&StudentConfig::paper(), &dev)?;
    let s_student = time(reps, || {
        student.forward(&frames).expect("student");
    });
    let s_teacher = time(reps, || {
        backbone
            .cls(&pre.apply(&frames, 14).expect("preprocess"))
            .expect("teacher");
    });
    println!(
        "student CNN ({} params) 64×64: {:8.2} images/s; teacher {:8.2} images/s; speed-up ×{:.1}",
        student.param_count(),
        batch as f64 / s_student,
        batch as f64 / s_teacher,
        s_teacher / s_student
    );

    Ok(())
}
