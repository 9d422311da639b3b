//! The `girl-eval` binary: output shapes of `aggregate` and `pi`, the files of `report`, and
//! clear errors for an empty task, a NaN score and an unknown method.
//!
//! Runs use a few hundred resamples: these tests check plumbing, not statistics.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

const SCORES: &str = r#"{
  "girl":    {"cheetah-run": [0.81, 0.77, 0.9, 0.84], "door": [0.6, 0.7, 0.65, 0.5], "reach": [1.0, 0.9, 0.95, 1.0]},
  "dreamer": {"cheetah-run": [0.6, 0.7, 0.62, 0.66], "door": [0.4, 0.45, 0.5, 0.3], "reach": [0.8, 0.9, 0.7, 0.85]},
  "tdmpc2":  {"cheetah-run": [0.7, 0.72, 0.69], "door": [0.55, 0.6, 0.5], "reach": [0.9, 0.85, 0.95]}
}"#;

fn dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("girl-eval-cli-{name}"));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn scores_file(d: &Path, text: &str) -> PathBuf {
    let p = d.join("scores.json");
    std::fs::write(&p, text).unwrap();
    p
}

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_girl-eval"))
        .args(args)
        .output()
        .unwrap()
}

fn ok_json(out: Output) -> Value {
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn aggregate_prints_the_documented_json() {
    let d = dir("aggregate");
    let f = scores_file(&d, SCORES);
    let v = ok_json(run(&[
        "aggregate",
        "--input",
        f.to_str().unwrap(),
        "--reps",
        "300",
        "--seed",
        "3",
    ]));
    for m in ["girl", "dreamer", "tdmpc2"] {
        for k in ["iqm", "median", "mean", "optimality_gap"] {
            let ci = &v["methods"][m][k];
            let (p, lo, hi) = (
                ci["point"].as_f64().unwrap(),
                ci["lo"].as_f64().unwrap(),
                ci["hi"].as_f64().unwrap(),
            );
            assert!(lo <= p && p <= hi, "{m}/{k}: {ci}");
        }
    }
    let bca = ok_json(run(&[
        "aggregate",
        "--input",
        f.to_str().unwrap(),
        "--reps",
        "300",
        "--method",
        "bca",
        "--confidence",
        "0.9",
    ]));
    assert!(bca["methods"]["girl"]["iqm"]["lo"].is_number());
    let again = ok_json(run(&[
        "aggregate",
        "--input",
        f.to_str().unwrap(),
        "--reps",
        "300",
        "--seed",
        "3",
    ]));
    assert_eq!(v, again, "seeded runs repeat");
}

#[test]
fn pi_prints_the_documented_json() {
    let d = dir("pi");
    let f = scores_file(&d, SCORES);
    let v = ok_json(run(&[
        "pi",
        "--input",
        f.to_str().unwrap(),
        "--x",
        "girl",
        "--y",
        "tdmpc2",
        "--reps",
        "300",
    ]));
    let pi = &v["pi"];
    assert!(
        pi["point"].as_f64().unwrap() > 0.5 && pi["lo"].is_number() && pi["hi"].is_number(),
        "{v}"
    );
}

#[test]
fn report_writes_tables_and_plots() {
    let d = dir("report");
    let f = scores_file(&d, SCORES);
    let drift = d.join("drift.json");
    std::fs::write(&drift, r#"{"girl": {"250": [0.1, 0.2, 0.15], "1000": [0.5, 0.6, 0.4]}, "dreamer": {"250": [0.3, 0.4, 0.2], "1000": [1.2, 1.0, 1.4]}}"#).unwrap();
    let curves = d.join("curves.json");
    std::fs::write(&curves, r#"{"girl": {"0": {"a": [0.0, 0.1]}, "1000": {"a": [0.5, 0.6]}}, "dreamer": {"0": {"a": [0.0, 0.0]}, "1000": {"a": [0.3, 0.5]}}}"#).unwrap();
    let phase = d.join("phase.json");
    std::fs::write(&phase, r#"[{"seed": "0", "dfm": 1e-7, "solved": true}, {"seed": "1", "dfm": 1e-5, "solved": false}]"#).unwrap();
    let out = d.join("out");
    let o = run(&[
        "report",
        "--input",
        f.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--reps",
        "200",
        "--profile-reps",
        "100",
        "--drift",
        drift.to_str().unwrap(),
        "--curves",
        curves.to_str().unwrap(),
        "--phase",
        phase.to_str().unwrap(),
    ]);
    assert!(
        o.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    for name in [
        "aggregates.json",
        "aggregates.csv",
        "pi.json",
        "pi.csv",
        "wilcoxon.json",
        "wilcoxon.csv",
        "profiles.json",
        "report.md",
        "phase.json",
        "dfm.json",
        "curves.json",
        "aggregates.svg",
        "aggregates.png",
        "pi.svg",
        "pi.png",
        "profiles.svg",
        "profiles.png",
        "dfm.svg",
        "dfm.png",
        "curves.svg",
        "curves.png",
    ] {
        let p = out.join(name);
        assert!(
            p.metadata().map(|m| m.len() > 0).unwrap_or(false),
            "missing {name}"
        );
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("| girl |") && md.contains("Not tested"), "{md}");
    let phase: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("phase.json")).unwrap()).unwrap();
    assert_eq!(phase["accuracy"], 1.0);
    let png = std::fs::read(out.join("aggregates.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
}

fn fails_with(text: &str, args: &[&str], needle: &str) {
    let d = dir(&format!(
        "err-{}",
        needle.replace(|c: char| !c.is_alphanumeric(), "")
    ));
    let f = scores_file(&d, text);
    let mut all = vec![args[0], "--input", f.to_str().unwrap()];
    all.extend_from_slice(&args[1..]);
    let o = run(&all);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "expected failure for {text}");
    assert!(
        err.contains(needle),
        "stderr does not name the problem ({needle}): {err}"
    );
}

#[test]
fn bad_input_is_a_clear_error() {
    fails_with(
        r#"{"girl": {"a": [1.0], "b": []}}"#,
        &["aggregate", "--reps", "10"],
        "task `b` has no scores",
    );
    fails_with(
        r#"{"girl": {"a": [1.0, NaN]}}"#,
        &["aggregate", "--reps", "10"],
        "run 1: score NaN is not a finite number",
    );
    fails_with(
        r#"{"girl": {"a": [1.0, null]}}"#,
        &["aggregate", "--reps", "10"],
        "not a finite number",
    );
    fails_with(
        SCORES,
        &["pi", "--x", "girl", "--y", "sac", "--reps", "10"],
        "unknown method `sac`",
    );
    fails_with(
        SCORES,
        &["aggregate", "--reps", "10", "--method", "studentized"],
        "studentized",
    );
    fails_with(
        r#"{"girl": {"a": [1.0], "b": [1.0, 2.0]}}"#,
        &["aggregate", "--reps", "10"],
        "same number of runs",
    );
    fails_with(
        SCORES,
        &["aggregate", "--reps", "10", "--confidence", "1.5"],
        "confidence",
    );
}

#[test]
fn normalise_applies_the_table() {
    let d = dir("normalise");
    let f = scores_file(
        &d,
        r#"{"girl": {"cheetah-run": [500.0, 700.0], "reach": [0.5, 0.7]}}"#,
    );
    let v = ok_json(run(&[
        "aggregate",
        "--input",
        f.to_str().unwrap(),
        "--reps",
        "50",
        "--normalise",
    ]));
    assert!((v["methods"]["girl"]["mean"]["point"].as_f64().unwrap() - 0.6).abs() < 1e-12);
    let f = scores_file(&d, r#"{"girl": {"pong": [1.0]}}"#);
    let o = run(&["aggregate", "--input", f.to_str().unwrap(), "--normalize"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("not in the normalisation table"));
}
