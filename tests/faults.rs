//! Failure and recovery through the `girl` binary: a run killed at any crash point resumes to
//! the same result as an uninterrupted one (fault injection, `GIRL_CRASH_AT`), one writer per
//! run directory, `girl eval` writes nothing and needs no replay, and a fresh start does not
//! append to the metrics of a run that died before its first checkpoint.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("girl-faults-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// `girl train` on a tiny native run: Dreamer preset at the small size with small batches,
/// 260 env steps in episodes of 20, a checkpoint at every episode end, so that one run writes
/// about a hundred files.
fn train(dir: &Path) -> Command {
    train_for(dir, 260)
}

fn train_for(dir: &Path, steps: u64) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_girl"));
    c.args([
        "train",
        "--env",
        "native/reach",
        "--preset",
        "dreamer",
        "--size",
        "small",
    ])
    .args([
        "--steps",
        &steps.to_string(),
        "--prefill",
        "200",
        "--seed",
        "5",
        "--quiet",
    ])
    .args(["--eval-every", "0"])
    .args([
        "--set",
        "batch=4",
        "--set",
        "seq=8",
        "--set",
        "env_steps_per_update=4",
    ])
    .args(["--set", "checkpoint_every=20", "--set", "eval_episodes=1"])
    .args(["--set", "dfm_horizon=5", "--set", "log_every=1"])
    .args(["--set", "env_options.max_episode_steps=20"])
    .arg("--run-dir")
    .arg(dir)
    .env("CANDLE_NUM_THREADS", "1")
    .env_remove("GIRL_CRASH_AT");
    c
}

fn run(mut c: Command) -> Output {
    c.stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output()
        .unwrap()
}

/// What a finished run leaves that must not depend on interruptions: the latest checkpoint's
/// name, its tensors (byte for byte, as a hash) and its state (as text).
#[derive(Debug, PartialEq)]
struct Outcome {
    latest: String,
    tensors: u64,
    state: String,
}

fn outcome(dir: &Path) -> Outcome {
    use std::hash::{Hash, Hasher};
    let ck = dir.join("checkpoints");
    let latest = std::fs::read_to_string(ck.join("LATEST")).unwrap();
    let at = ck.join(latest.trim());
    let mut h = std::collections::hash_map::DefaultHasher::new();
    std::fs::read(at.join("tensors.safetensors"))
        .unwrap()
        .hash(&mut h);
    Outcome {
        latest,
        tensors: h.finish(),
        state: std::fs::read_to_string(at.join("state.json")).unwrap(),
    }
}

/// Every file under `dir` with its bytes.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.clone(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

/// Fault injection: the trainer is aborted at 50 crash points spread over a run's file writes
/// and deletions (temporary file written, renamed, old file removed: replay chunks and tails,
/// manifests, checkpoint tensors and state, `LATEST`, metrics), each time from a fresh
/// directory, then started again without the fault. Every restarted run must finish and
/// leave the uninterrupted run's checkpoint bit for bit, or refuse with an error naming a
/// file; it is never allowed to finish with a different result.
#[test]
fn a_run_killed_at_any_write_resumes_to_the_uninterrupted_result() {
    let want_dir = tmp("reference");
    let out = run(train(&want_dir));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let want = outcome(&want_dir);
    let trials: u64 = std::env::var("GIRL_FAULT_TRIALS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(50);
    // the crash points of one run, counted once (GIRL_CRASH_AT above the count never fires)
    let points = crash_points(&want_dir);
    let (mut crashed, mut refused) = (0, 0);
    for i in 0..trials {
        let at = 1 + (i * 7919) % points; // spread over the run, not only its start
        let dir = tmp(&format!("trial-{i}"));
        let mut c = train(&dir);
        c.env("GIRL_CRASH_AT", at.to_string());
        let first = run(c);
        if !first.status.success() {
            crashed += 1;
        }
        let again = run(train(&dir));
        if again.status.success() {
            let got = outcome(&dir);
            assert!(
                got == want,
                "crash point {at}: the resumed run finished with a different result: {}",
                if got.tensors != want.tensors {
                    "tensors differ".to_string()
                } else {
                    format!("state {} vs {}", got.state, want.state)
                }
            );
        } else {
            let err = String::from_utf8_lossy(&again.stderr);
            assert!(
                err.contains(dir.to_str().unwrap()),
                "crash point {at}: the restart failed without naming a file: {err}"
            );
            refused += 1;
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
    eprintln!(
        "fault injection: {trials} trials over {points} crash points, {crashed} crashed, \
         {} resumed to the uninterrupted result bit for bit, {refused} refused",
        trials - refused
    );
    assert!(
        crashed >= trials * 9 / 10,
        "only {crashed} of {trials} trials crashed"
    );
    assert_eq!(refused, 0, "a crash left a run that cannot resume");
    let _ = std::fs::remove_dir_all(&want_dir);
}

/// The number of crash points one uninterrupted run passes, found by bisection on whether
/// `GIRL_CRASH_AT = n` fires in a fresh directory.
fn crash_points(scratch: &Path) -> u64 {
    let fires = |n: u64| {
        let dir = scratch.with_extension(format!("count-{n}"));
        let _ = std::fs::remove_dir_all(&dir);
        let mut c = train(&dir);
        c.env("GIRL_CRASH_AT", n.to_string());
        let ok = run(c).status.success();
        let _ = std::fs::remove_dir_all(&dir);
        !ok
    };
    let (mut lo, mut hi) = (1u64, 512u64); // fires at lo; find the last n that fires
    while fires(hi) {
        hi *= 2;
    }
    while hi - lo > 1 {
        let mid = (lo + hi) / 2;
        if fires(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

fn spawn(mut c: Command) -> Child {
    c.stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// A second writer on a directory in use is refused at once with the owner's pid; the lock of
/// a dead process is taken over.
#[test]
fn one_writer_per_run_directory() {
    let dir = tmp("lock");
    let mut owner = spawn(train_for(&dir, 100_000));
    // wait until the owner holds the lock
    let lock = dir.join("LOCK");
    for _ in 0..600 {
        if lock.exists() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let second = run(train(&dir));
    owner.kill().unwrap();
    let _ = owner.wait();
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(!second.status.success());
    assert!(
        err.contains(&owner.id().to_string()) && err.contains("LOCK"),
        "{err}"
    );
    // the killed owner left its lock: the next run takes it over and finishes
    assert!(lock.exists());
    let third = run(train(&dir));
    assert!(
        third.status.success(),
        "{}",
        String::from_utf8_lossy(&third.stderr)
    );
    assert!(String::from_utf8_lossy(&third.stderr).contains("no longer runs"));
    assert!(!lock.exists(), "a finished run releases its lock");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `girl eval` reads the checkpoint only: every file is unchanged, and it runs with `replay/`
/// deleted.
#[test]
fn eval_is_read_only() {
    let dir = tmp("eval");
    assert!(run(train(&dir)).status.success());
    let before = snapshot(&dir);
    let eval = || {
        let mut c = Command::new(env!("CARGO_BIN_EXE_girl"));
        c.args(["eval", "--episodes", "1", "--run-dir"]).arg(&dir);
        run(c)
    };
    let out = eval();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let m: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(m["eval_return"].is_number(), "{m}");
    assert_eq!(
        snapshot(&dir),
        before,
        "girl eval changed the run directory"
    );
    std::fs::remove_dir_all(dir.join("replay")).unwrap();
    let out = eval();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A run killed before its first checkpoint and started again writes a metrics file of its
/// own: the old lines are moved aside, not appended to.
#[test]
fn a_fresh_start_rotates_the_metrics_of_a_run_without_checkpoint() {
    let dir = tmp("rotate");
    std::fs::create_dir_all(&dir).unwrap();
    let stale = "{\"kind\":\"episode\",\"metrics\":{\"env_step\":7,\"return\":1.0}}\n";
    std::fs::write(dir.join("metrics.jsonl"), stale).unwrap();
    assert!(run(train(&dir)).status.success());
    assert_eq!(
        std::fs::read_to_string(dir.join("metrics.jsonl.1")).unwrap(),
        stale
    );
    let fresh = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    assert!(
        !fresh.contains("\"env_step\":7,"),
        "old lines were appended to"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// SIGTERM (a scheduler's preemption) and SIGINT (Ctrl-C) make a run checkpoint at the next
/// episode end and exit cleanly; running it again resumes there and finishes.
#[test]
fn a_stop_signal_checkpoints_and_exits_cleanly() {
    for signal in ["TERM", "INT"] {
        let dir = tmp(&format!("signal-{signal}"));
        let mut owner = spawn(train_for(&dir, 100_000));
        // wait for training to be under way (a few episodes logged)
        let metrics = dir.join("metrics.jsonl");
        for _ in 0..1500 {
            let lines = std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count());
            if lines >= 12 {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let killed = Command::new("kill")
            .args([&format!("-{signal}"), &owner.id().to_string()])
            .status()
            .unwrap();
        assert!(killed.success());
        let status = owner.wait().unwrap();
        let mut err = String::new();
        std::io::Read::read_to_string(owner.stderr.as_mut().unwrap(), &mut err).unwrap();
        assert!(status.success(), "SIG{signal}: {status} {err}");
        assert!(err.contains("stopped on request"), "{err}");
        assert!(!dir.join("LOCK").exists(), "the lock is released");
        let stopped = outcome(&dir);
        let step: u64 = stopped.latest.trim()["ckpt-".len()..].parse().unwrap();
        assert!(step > 0 && step < 100_000, "checkpoint at {step}");
        // the same run, resumed, goes on from there to a nearer end
        let again = run(train_for(&dir, step + 40));
        assert!(
            again.status.success(),
            "{}",
            String::from_utf8_lossy(&again.stderr)
        );
        assert_ne!(outcome(&dir).latest, stopped.latest);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
