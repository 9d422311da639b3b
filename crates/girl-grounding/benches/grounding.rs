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

fn torch_python() -> Option<PathBuf> {
    if std::env::var("GIRL_BENCH_NO_TORCH").is_ok() {
        return None;
    }
    if let Ok(p) = std::env::var("GIRL_TORCH_PYTHON") {
        return Some(PathBuf::from(p));
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    [
        root.join(".venv-torch/bin/python"),
        PathBuf::from("/work/main/.venv-torch/bin/python"),
    ]
    .into_iter()
    .find(|p| p.is_file())
}

fn main() -> anyhow::Result<()> {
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
    let mut candle_rate = Vec::new();
    // 224×224 frames stay 224 (16×16 patches); 64×64 frames are resized to 70×70 (5×5).
    for input in [224usize, 64] {
        let frames = Noise::new(1).rand((batch, 3, input, input), DType::F32, &dev)?;
        let x = pre.apply(&frames, 14)?;
        let side = x.dim(2)?;
        let s = time(reps, || {
            backbone.cls(&x).expect("forward");
        });
        let sp = time(reps, || {
            pre.apply(&frames, 14).expect("preprocess");
        });
        println!("candle  DINOv2-B/14 input {input}×{input} (model {side}×{side}): {:8.2} images/s ({s:.3} s/batch; preprocessing {:.4} s/batch)", batch as f64 / s, sp);
        candle_rate.push((input, side, batch as f64 / s));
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

    match torch_python() {
        None => println!("pytorch: skipped (no Python with torch found; set GIRL_TORCH_PYTHON)"),
        Some(py) => {
            let script =
                Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/bench_dinov2_torch.py");
            let sizes = candle_rate
                .iter()
                .map(|(_, side, _)| side.to_string())
                .collect::<Vec<_>>()
                .join(",");
            let out = Command::new(&py)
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
                Ok(o) if o.status.success() => {
                    for line in String::from_utf8_lossy(&o.stdout).lines() {
                        let v: serde_json::Value = serde_json::from_str(line)?;
                        let side = v["size"].as_u64().unwrap_or(0) as usize;
                        let rate = v["images_per_s"].as_f64().unwrap_or(f64::NAN);
                        let ours = candle_rate
                            .iter()
                            .find(|(_, s, _)| *s == side)
                            .map(|(_, _, r)| *r)
                            .unwrap_or(f64::NAN);
                        println!("pytorch DINOv2-B/14 model {side}×{side}: {rate:8.2} images/s (torch {}, {} threads); candle/pytorch = {:.2}", v["torch"], v["threads"], ours / rate);
                    }
                }
                Ok(o) => println!(
                    "pytorch: failed: {}",
                    String::from_utf8_lossy(&o.stderr)
                        .lines()
                        .last()
                        .unwrap_or("")
                ),
                Err(e) => println!("pytorch: could not run {}: {e}", py.display()),
            }
        }
    }
    Ok(())
}
