//! The gymnasium bridge (feature `gymnasium`): DMC (through shimmy), the distractor DMC
//! variants, Adroit (gymnasium-robotics), Meta-World MT10 and any gymnasium id, in an
//! embedded CPython.
//!
//! * The venv is found through `VIRTUAL_ENV` (else `.venv` in the current folder) and put on
//!   `sys.path` with `site.addsitedir`; `build.rs` sets the rpath to the interpreter's LIBDIR.
//! * `MUJOCO_GL` is chosen before the interpreter starts: the caller's value if set, else `egl`
//!   if it renders, else `osmesa` (probed in a child process, see [`crate::doctor()`]).
//! * A Python exception, a closed env, or a NaN/inf in an observation or reward is
//!   [`girl_traits::Error::Env`] naming the env id and the step.
//!
//! The Python side is `bridge.py` beside this file: every env is wrapped in an object with
//! `reset(seed)` / `step(action)` returning float32 state, uint8 frames and plain scalars.
//! All Python runs on one dedicated thread (see [`with_python`]).

use std::cell::Cell;
use std::ffi::CString;
use std::sync::atomic::{AtomicU64, AtomicU8, Ordering};
use std::sync::mpsc::{channel, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex, Once, OnceLock};
use std::time::Duration;

use numpy::{PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyModule;

use girl_traits::{
    check_finite_step, BoxSpace, Env, Error, Image, Info, Observation, ObservationSpace,
    PixelSpace, Step,
};

use crate::options::{Distractor, EnvOptions};
use crate::{EnvError, Result};

const BRIDGE_PY: &str = include_str!("bridge.py");

type Job = Box<dyn FnOnce(Python<'_>) + Send>;

/// All Python runs on one dedicated thread. MuJoCo's EGL/OSMesa contexts are bound to the
/// thread that made them, and calling the interpreter from many threads (cargo's test
/// threads, an agent's actors) deadlocked in the GIL hand-off in our tests; one thread fed by
/// a channel has neither problem, and it makes [`GymEnv`] `Send`.
static WORKER: OnceLock<Mutex<Sender<Job>>> = OnceLock::new();
static MODULE: OnceLock<std::result::Result<Py<PyModule>, String>> = OnceLock::new();
static ENV_SETUP: Once = Once::new();
/// The call the Python thread is running now (its number and label), and the number of a call
/// that passed its deadline while running: while both are the same call, new calls fail at once
/// instead of queueing behind it.
static RUNNING: Mutex<Running> = Mutex::new(Running {
    now: None,
    late: None,
});
static NEXT_CALL: AtomicU64 = AtomicU64::new(0);

thread_local! {
    /// Set on the Python thread: a bridge call from inside a bridge call would wait for itself.
    static ON_PYTHON_THREAD: Cell<bool> = const { Cell::new(false) };
}

/// What the Python thread runs (see [`RUNNING`]).
struct Running {
    /// The call running now: its number and label.
    now: Option<(u64, String)>,
    /// The number of a call that passed its deadline while running.
    late: Option<u64>,
}

const QUEUED: u8 = 0;
const STARTED: u8 = 1;
const CANCELLED: u8 = 2;

fn running() -> std::sync::MutexGuard<'static, Running> {
    RUNNING.lock().unwrap_or_else(|e| e.into_inner())
}

/// Picks `MUJOCO_GL` and `VIRTUAL_ENV` before the interpreter starts (Python copies the
/// environment at start-up, so later changes would not reach `os.environ`).
fn setup_environment() {
    ENV_SETUP.call_once(|| {
        if std::env::var_os("VIRTUAL_ENV").is_none() {
            if let Ok(abs) = std::fs::canonicalize(".venv") {
                std::env::set_var("VIRTUAL_ENV", abs);
            }
        }
        if std::env::var_os("MUJOCO_GL").is_none() {
            let gl = if crate::doctor::gl_probe(&crate::doctor::venv_dir(), "egl") {
                "egl"
            } else {
                "osmesa"
            };
            std::env::set_var("MUJOCO_GL", gl);
        }
        if std::env::var_os("PYOPENGL_PLATFORM").is_none() {
            let gl = std::env::var("MUJOCO_GL").unwrap_or_default();
            std::env::set_var("PYOPENGL_PLATFORM", gl);
        }
    });
}

fn bridge_error(context: &str, message: String) -> Error {
    Error::Env {
        env: context.to_string(),
        step: 0,
        message,
    }
}

fn dead(context: &str) -> Error {
    bridge_error(
        context,
        "the embedded Python interpreter is gone (its thread died); restart the process".into(),
    )
}

/// Runs `f` on the Python thread and waits for its result, at most `deadline`.
///
/// `call` names the call in errors (`step`, `reset`, ...). Errors, all `Error::Env` naming
/// `context`: the interpreter is gone; the call came from the Python thread itself (a bridge
/// call inside a bridge call, which would wait for itself); an earlier call passed its deadline
/// and is still running (the thread is taken, so this one fails at once); this call passed its
/// deadline, running or still queued. A queued call that passed its deadline never runs; a
/// running one cannot be stopped (Python has no safe way to), so its result is dropped when it
/// returns and the thread serves the next call.
fn on_python<R: Send + 'static>(
    context: &str,
    call: &str,
    deadline: Duration,
    f: impl FnOnce(Python<'_>) -> R + Send + 'static,
) -> girl_traits::Result<R> {
    if ON_PYTHON_THREAD.with(Cell::get) {
        return Err(bridge_error(
            context,
            format!(
                "`{call}` was called from inside another call into the Python bridge (for \
                 example from a `with_python` closure); the bridge is not re-entrant: make the \
                 call after the outer one returns"
            ),
        ));
    }
    let holder = {
        let g = running();
        match (&g.now, g.late) {
            (Some((id, label)), Some(late)) if *id == late => Some(label.clone()),
            _ => None,
        }
    };
    if let Some(label) = holder {
        return Err(bridge_error(
            context,
            format!(
                "`{call}` not started: the Python thread is still inside {label}, which \
                 passed its deadline; the call may never return (restart the process, or \
                 raise EnvOptions::bridge_timeout_s / {} if it was only slow)",
                crate::BRIDGE_TIMEOUT_VAR
            ),
        ));
    }
    let worker = WORKER.get_or_init(|| {
        setup_environment();
        let (tx, rx) = channel::<Job>();
        std::thread::Builder::new()
            .name("girl-envs-python".into())
            .spawn(move || {
                ON_PYTHON_THREAD.with(|c| c.set(true));
                for job in rx {
                    Python::attach(job);
                }
            })
            .expect("spawning the Python thread");
        Mutex::new(tx)
    });
    let id = NEXT_CALL.fetch_add(1, Ordering::Relaxed);
    let label = format!("`{call}` of {context}");
    let state = Arc::new(AtomicU8::new(QUEUED));
    let (tx, rx) = channel();
    let (job_state, job_label) = (Arc::clone(&state), label.clone());
    let job: Job = Box::new(move |py| {
        if job_state
            .compare_exchange(QUEUED, STARTED, Ordering::AcqRel, Ordering::Acquire)
            .is_err()
        {
            return; // its caller gave up while it waited
        }
        running().now = Some((id, job_label));
        let r = f(py);
        {
            let mut g = running();
            g.now = None;
            if g.late == Some(id) {
                g.late = None;
            }
        }
        let _ = tx.send(r);
    });
    worker
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .send(job)
        .map_err(|_| dead(context))?;
    match rx.recv_timeout(deadline) {
        Ok(r) => Ok(r),
        Err(RecvTimeoutError::Disconnected) => Err(dead(context)),
        Err(RecvTimeoutError::Timeout) => {
            let never_started = state
                .compare_exchange(QUEUED, CANCELLED, Ordering::AcqRel, Ordering::Acquire)
                .is_ok();
            let message = if never_started {
                let ahead = running().now.as_ref().map(|(_, l)| l.clone());
                format!(
                    "{label} passed its deadline of {:.1} s before it started (the Python \
                     thread was busy{}); it will not run",
                    deadline.as_secs_f64(),
                    ahead.map(|l| format!(" with {l}")).unwrap_or_default()
                )
            } else {
                let mut g = running();
                if g.now.as_ref().map(|(i, _)| *i) == Some(id) {
                    g.late = Some(id);
                }
                format!(
                    "{label} did not return within its deadline of {:.1} s (EnvOptions::\
                     bridge_timeout_s, or {}); the env must be reset before its next step",
                    deadline.as_secs_f64(),
                    crate::BRIDGE_TIMEOUT_VAR
                )
            };
            // a result that arrived between the timeout and the state check still counts
            match rx.try_recv() {
                Ok(r) => Ok(r),
                Err(_) => Err(bridge_error(context, message)),
            }
        }
    }
}

/// Runs `f` with the embedded interpreter on the bridge's Python thread, set up as the bridge
/// needs it (`MUJOCO_GL`, `VIRTUAL_ENV`, the venv on `sys.path`), waiting at most
/// [`crate::default_bridge_timeout`]. Calling the bridge (this, or an env's methods) from inside
/// `f` is an error, not a deadlock.
pub fn with_python<R: Send + 'static>(
    f: impl FnOnce(Python<'_>) -> R + Send + 'static,
) -> Result<R> {
    let r = on_python(
        "gymnasium bridge",
        "with_python",
        crate::default_bridge_timeout(),
        move |py| module(py).map(|_| f(py)),
    )?;
    r
}

/// The bridge module, loaded once per process (on the Python thread).
fn module(py: Python<'_>) -> Result<Bound<'_, PyModule>> {
    let m = MODULE.get_or_init(|| {
        let code = CString::new(BRIDGE_PY).map_err(|e| e.to_string())?;
        PyModule::from_code(py, &code, c"girl_envs_bridge.py", c"girl_envs_bridge")
            .map(|m| m.unbind())
            .map_err(|e| {
                format!(
                    "loading the bridge (is the venv set up? run scripts/setup-python.sh): {}",
                    py_message(py, &e)
                )
            })
    });
    match m {
        Ok(m) => Ok(m.bind(py).clone()),
        Err(e) => Err(EnvError::Traits(Error::Env {
            env: "gymnasium bridge".into(),
            step: 0,
            message: e.clone(),
        })),
    }
}

fn py_message(py: Python<'_>, e: &PyErr) -> String {
    let tb = e
        .traceback(py)
        .and_then(|t| t.format().ok())
        .map(|s| {
            s.lines()
                .rev()
                .take(6)
                .collect::<Vec<_>>()
                .into_iter()
                .rev()
                .collect::<Vec<_>>()
                .join(" | ")
        })
        .unwrap_or_default();
    if tb.is_empty() {
        e.to_string()
    } else {
        format!("{e} (traceback: {tb})")
    }
}

/// Splits a bridge id into the Python side's `(kind, name, distractor)`.
fn parse(id: &str) -> Option<(&'static str, String, bool)> {
    let (prefix, rest) = id.split_once('/')?;
    Some(match prefix {
        "gym" => ("gym", rest.to_string(), false),
        "adroit" if ["door", "hammer", "pen"].contains(&rest) => {
            ("adroit", rest.to_string(), false)
        }
        "mt10" if crate::MT10_IDS.contains(&id) => ("mt10", rest.to_string(), false),
        "dmc" => {
            if let Some(base) = rest.strip_suffix("-D") {
                // Cheetah-Run-D → cheetah-run
                let name = base.to_ascii_lowercase();
                if !["cheetah-run", "humanoid-walk", "dog-run"].contains(&name.as_str()) {
                    return None;
                }
                ("dmc", name, true)
            } else if crate::DMC_IDS.contains(&id) || is_dmc_name(rest) {
                ("dmc", rest.to_string(), false)
            } else {
                return None;
            }
        }
        _ => return None,
    })
}

/// Whether `name` has the shape of a dm_control suite task, `domain-task` in lower case with
/// underscores (`walker-walk`, `ball_in_cup-catch`, `finger-turn_hard`); whether the suite has
/// it is checked on the Python side, against `dm_control.suite.ALL_TASKS`.
fn is_dmc_name(name: &str) -> bool {
    let word = |w: &str| {
        !w.is_empty()
            && w.bytes()
                .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_')
    };
    matches!(name.split_once('-'), Some((d, t)) if word(d) && word(t))
}

/// What one `reset`/`step` brings back from Python, as owned Rust values.
struct Raw {
    state: Option<Vec<f32>>,
    pixels: Option<(Vec<usize>, Vec<u8>)>,
    reward: f64,
    terminated: bool,
    truncated: bool,
    success: Option<bool>,
}

fn raw(state: Option<PyReadonlyArray1<'_, f32>>, pixels: Option<PyReadonlyArray3<'_, u8>>) -> Raw {
    Raw {
        state: state.map(|a| a.as_array().to_vec()),
        pixels: pixels.map(|p| (p.shape().to_vec(), p.as_array().iter().copied().collect())),
        reward: 0.0,
        terminated: false,
        truncated: false,
        success: None,
    }
}

/// An env living in the embedded Python (on the bridge's Python thread).
pub struct GymEnv {
    id: String,
    handle: Arc<Py<PyAny>>,
    obs_space: ObservationSpace,
    act_space: BoxSpace,
    limit: Option<usize>,
    t: usize,
    live: bool,
    closed: bool,
    timeout: Duration,
}

/// Builds a bridge env (see [`crate::make`] for the ids).
pub fn make(id: &str, opts: &EnvOptions) -> Result<Box<dyn Env>> {
    Ok(Box::new(GymEnv::new(id, opts)?))
}

struct Built {
    handle: Py<PyAny>,
    low: Vec<f32>,
    high: Vec<f32>,
    obs_dim: usize,
    limit: Option<usize>,
}

impl GymEnv {
    /// Builds the env `id` (`gym/...`, `dmc/...`, `adroit/...`, `mt10/...`).
    pub fn new(id: &str, opts: &EnvOptions) -> Result<Self> {
        opts.validate()?;
        let (kind, name, distract_id) = parse(id).ok_or_else(|| EnvError::UnknownEnv {
            id: id.to_string(),
            known: crate::known_ids(),
        })?;
        let frames = match &opts.distractor {
            Distractor::Images { paths, .. } => paths.first().map(|p| p.display().to_string()),
            _ => None,
        };
        let distract = distract_id || matches!(opts.distractor, Distractor::Images { .. });
        if distract && !opts.obs.has_pixels() {
            return Err(girl_traits::Error::invalid(
                "EnvOptions.obs",
                format!("{id} is a distractor task: it needs pixel observations"),
            )
            .into());
        }
        let (want_state, want_pixels, h, w, repeat) = (
            opts.obs.has_state(),
            opts.obs.has_pixels(),
            opts.height,
            opts.width,
            opts.action_repeat,
        );
        let id_owned = id.to_string();
        let timeout = opts.bridge_timeout();
        let built = on_python(id, "make", timeout, move |py| -> Result<Built> {
            let m = module(py)?;
            let err = |e: PyErr| {
                EnvError::Traits(Error::Env {
                    env: id_owned.clone(),
                    step: 0,
                    message: py_message(py, &e),
                })
            };
            let hnd = m
                .getattr("make")
                .and_then(|f| {
                    f.call1((
                        kind,
                        name.as_str(),
                        want_state,
                        want_pixels,
                        h,
                        w,
                        repeat,
                        distract,
                        frames,
                    ))
                })
                .map_err(err)?;
            let low: PyReadonlyArray1<'_, f32> = hnd
                .getattr("act_low")
                .and_then(|v| v.extract())
                .map_err(err)?;
            let high: PyReadonlyArray1<'_, f32> = hnd
                .getattr("act_high")
                .and_then(|v| v.extract())
                .map_err(err)?;
            let obs_dim: usize = hnd
                .getattr("obs_dim")
                .and_then(|v| v.extract())
                .map_err(err)?;
            let limit: Option<usize> = hnd
                .getattr("limit")
                .and_then(|v| v.extract())
                .map_err(err)?;
            Ok(Built {
                low: low.as_array().to_vec(),
                high: high.as_array().to_vec(),
                obs_dim,
                limit,
                handle: hnd.unbind(),
            })
        })??;
        let act_space = BoxSpace::new(built.low, built.high)?;
        let state = want_state
            .then(|| BoxSpace::uniform(built.obs_dim, f32::NEG_INFINITY, f32::INFINITY))
            .transpose()?;
        let pixels = want_pixels.then_some(PixelSpace {
            height: h,
            width: w,
            channels: 3,
        });
        Ok(Self {
            id: id.to_string(),
            handle: Arc::new(built.handle),
            obs_space: ObservationSpace { state, pixels },
            act_space,
            limit: opts.max_episode_steps.or(built.limit),
            t: 0,
            live: false,
            closed: false,
            timeout,
        })
    }

    fn error(&self, step: usize, message: String) -> Error {
        Error::Env {
            env: self.id.clone(),
            step,
            message,
        }
    }

    fn observation(&self, step: usize, r: &mut Raw) -> girl_traits::Result<Observation> {
        let state = r.state.take();
        if let (Some(s), Some(b)) = (&state, &self.obs_space.state) {
            if s.len() != b.dim() {
                return Err(self.error(
                    step,
                    format!(
                        "observation has {} entries, the space says {}",
                        s.len(),
                        b.dim()
                    ),
                ));
            }
        }
        let pixels = match (r.pixels.take(), self.obs_space.pixels) {
            (Some((shape, data)), Some(space)) => {
                if shape != [space.height, space.width, 3] {
                    return Err(self.error(
                        step,
                        format!(
                            "frame of shape {shape:?}, expected [{}, {}, 3]",
                            space.height, space.width
                        ),
                    ));
                }
                Some(Image { space, data })
            }
            (None, None) => None,
            _ => {
                return Err(self.error(step, "the frame and the observation space disagree".into()))
            }
        };
        Ok(Observation { state, pixels })
    }

    /// For distractor DMC tasks: which pixels of the last frame were background (MuJoCo's
    /// segmentation: no geom, or the floor) and so were replaced by the distractor.
    pub fn background_mask(&self) -> Option<Vec<bool>> {
        let h = Arc::clone(&self.handle);
        on_python(&self.id, "last_mask", self.timeout, move |py| {
            let m = h.bind(py).getattr("last_mask").ok()?;
            let a: PyReadonlyArray2<'_, bool> = m.extract().ok()?;
            Some(a.as_array().iter().copied().collect::<Vec<bool>>())
        })
        .ok()
        .flatten()
    }

    /// Closes the Python env; later calls are errors naming the env.
    pub fn close(&mut self) {
        if !self.closed {
            let h = Arc::clone(&self.handle);
            let _ = on_python(&self.id, "close", self.timeout, move |py| {
                let _ = h.bind(py).call_method0("close");
            });
            self.closed = true;
            self.live = false;
        }
    }
}

impl Drop for GymEnv {
    fn drop(&mut self) {
        self.close();
        // Release the Python object on the Python thread.
        let h = Arc::clone(&self.handle);
        let _ = on_python(&self.id, "drop", self.timeout, move |_py| drop(h));
    }
}

impl Env for GymEnv {
    fn id(&self) -> &str {
        &self.id
    }

    fn observation_space(&self) -> &ObservationSpace {
        &self.obs_space
    }

    fn action_space(&self) -> &BoxSpace {
        &self.act_space
    }

    fn max_episode_steps(&self) -> Option<usize> {
        self.limit
    }

    fn reset(&mut self, seed: Option<u64>) -> girl_traits::Result<(Observation, Info)> {
        if self.closed {
            return Err(self.error(self.t, "the Python env was closed".into()));
        }
        self.t = 0;
        self.live = false;
        let seed = seed.map(fold_seed);
        let (h, id) = (Arc::clone(&self.handle), self.id.clone());
        let mut r = on_python(&self.id, "reset", self.timeout, move |py| {
            let res = h
                .bind(py)
                .call_method1("reset", (seed,))
                .map_err(|e| py_message(py, &e))?;
            let (s, p, ok): (
                Option<PyReadonlyArray1<'_, f32>>,
                Option<PyReadonlyArray3<'_, u8>>,
                Option<bool>,
            ) = res.extract().map_err(|e: PyErr| py_message(py, &e))?;
            let mut r = raw(s, p);
            r.success = ok;
            Ok::<_, String>(r)
        })?
        .map_err(|m| Error::Env {
            env: id,
            step: 0,
            message: m,
        })?;
        let obs = self.observation(0, &mut r)?;
        check_finite_step(&self.id, 0, obs.state.as_deref(), 0.0)?;
        self.live = true;
        Ok((
            obs,
            Info {
                success: r.success,
                ..Info::default()
            },
        ))
    }

    fn step(&mut self, action: &[f32]) -> girl_traits::Result<Step> {
        if self.closed {
            return Err(self.error(self.t, "the Python env was closed".into()));
        }
        if !self.live {
            return Err(Error::NeedsReset {
                env: self.id.clone(),
            });
        }
        let a = self.act_space.clip_action(&self.id, action)?;
        let step = self.t + 1;
        let h = Arc::clone(&self.handle);
        // until the call returns a valid step, the env needs a reset (a call past its deadline
        // may still change the Python env's state)
        self.live = false;
        let mut r = on_python(&self.id, "step", self.timeout, move |py| {
            let arr = numpy::PyArray1::from_vec(py, a);
            let res = h
                .bind(py)
                .call_method1("step", (arr,))
                .map_err(|e| py_message(py, &e))?;
            type Out<'py> = (
                Option<PyReadonlyArray1<'py, f32>>,
                Option<PyReadonlyArray3<'py, u8>>,
                f64,
                bool,
                bool,
                Option<bool>,
            );
            let (s, p, rew, term, trunc, ok): Out<'_> =
                res.extract().map_err(|e: PyErr| py_message(py, &e))?;
            let mut r = raw(s, p);
            (r.reward, r.terminated, r.truncated, r.success) = (rew, term, trunc, ok);
            Ok::<_, String>(r)
        })?
        .map_err(|m| self.error(step, m))?;
        self.t = step;
        let obs = self.observation(step, &mut r)?;
        if let Err(e) = check_finite_step(&self.id, step, obs.state.as_deref(), r.reward) {
            self.live = false;
            return Err(e);
        }
        let mut truncated = r.truncated;
        if let Some(l) = self.limit {
            if self.t >= l && !r.terminated {
                truncated = true;
            }
        }
        self.live = !(r.terminated || truncated);
        Ok(Step {
            obs,
            reward: r.reward,
            terminated: r.terminated,
            truncated,
            info: Info {
                success: r.success,
                ..Info::default()
            },
        })
    }
}

/// A reset seed folded into 32 bits: dm_control (through shimmy) seeds numpy's legacy
/// `RandomState`, which rejects seeds of 2³² and above, and the trainer's held-out episodes use
/// seeds near 2⁶³. Seeds below 2³² pass unchanged.
pub fn fold_seed(seed: u64) -> u32 {
    if seed <= u64::from(u32::MAX) {
        seed as u32
    } else {
        // splitmix64's finaliser, then the high half: distinct large seeds stay distinct
        // (up to 32-bit collisions)
        let mut z = seed;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 32) as u32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_fold_into_32_bits() {
        assert_eq!(fold_seed(7), 7);
        assert_eq!(fold_seed(u64::from(u32::MAX)), u32::MAX);
        let big = u64::MAX / 2;
        assert_ne!(fold_seed(big), fold_seed(big + 1));
        assert_eq!(fold_seed(big), fold_seed(big));
    }

    #[test]
    fn ids_parse_into_bridge_kinds() {
        assert_eq!(
            parse("dmc/cheetah-run"),
            Some(("dmc", "cheetah-run".into(), false))
        );
        assert_eq!(
            parse("dmc/Cheetah-Run-D"),
            Some(("dmc", "cheetah-run".into(), true))
        );
        assert_eq!(
            parse("mt10/reach-v3"),
            Some(("mt10", "reach-v3".into(), false))
        );
        assert_eq!(parse("adroit/pen"), Some(("adroit", "pen".into(), false)));
        assert_eq!(
            parse("gym/Pendulum-v1"),
            Some(("gym", "Pendulum-v1".into(), false))
        );
        assert_eq!(
            parse("dmc/walker-walk"),
            Some(("dmc", "walker-walk".into(), false))
        );
        assert_eq!(
            parse("dmc/ball_in_cup-catch"),
            Some(("dmc", "ball_in_cup-catch".into(), false))
        );
        assert_eq!(parse("dmc/nope"), None);
        assert_eq!(parse("dmc/Walker-Walk"), None);
        assert_eq!(parse("dmc/walker-"), None);
        assert_eq!(parse("mt10/nope-v3"), None);
    }
}
