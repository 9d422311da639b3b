//! The gymnasium bridge (feature `gymnasium`): DMC (through shimmy), the distractor DMC
//! variants, Adroit (gymnasium-robotics), Meta-World MT10 and any gymnasium id, in an
//! embedded CPython.
//!
//! * The venv is found through `VIRTUAL_ENV` (else `.venv` in the current folder) and put on
//!   `sys.path` with `site.addsitedir`; `build.rs` sets the rpath to the interpreter's LIBDIR.
//! * `MUJOCO_GL` is chosen before the interpreter starts: the caller's value if set, else `egl`
//!   if it renders, else `osmesa` (probed in a child process, see [`crate::doctor`]).
//! * A Python exception, a closed env, or a NaN/inf in an observation or reward is
//!   [`girl_traits::Error::Env`] naming the env id and the step.
//!
//! The Python side is `bridge.py` beside this file: every env is wrapped in an object with
//! `reset(seed)` / `step(action)` returning float32 state, uint8 frames and plain scalars.

use std::ffi::CString;
use std::sync::Once;

use numpy::{PyReadonlyArray1, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::PyModule;

use girl_traits::{
    check_finite_step, BoxSpace, Env, Error, Image, Info, Observation, ObservationSpace,
    PixelSpace, Step,
};

use crate::options::{Distractor, EnvOptions};
use crate::{EnvError, Result};

const BRIDGE_PY: &str = include_str!("bridge.py");

static MODULE: PyOnceLock<std::result::Result<Py<PyModule>, String>> = PyOnceLock::new();
static ENV_SETUP: Once = Once::new();

/// Picks `MUJOCO_GL` and `VIRTUAL_ENV` before the interpreter starts (Python copies the
/// environment at start-up, so later changes would not reach `os.environ`).
fn setup_environment() {
    ENV_SETUP.call_once(choose_gl);
}

fn choose_gl() {
    if std::env::var_os("MUJOCO_GL").is_none() {
        let report = crate::doctor::gl_probe(&crate::doctor::venv_dir(), "egl");
        let gl = if report { "egl" } else { "osmesa" };
        // Set once, before the interpreter starts.
        std::env::set_var("MUJOCO_GL", gl);
        std::env::set_var("PYOPENGL_PLATFORM", gl);
    } else if std::env::var_os("PYOPENGL_PLATFORM").is_none() {
        let gl = std::env::var("MUJOCO_GL").unwrap_or_default();
        std::env::set_var("PYOPENGL_PLATFORM", gl);
    }
    if std::env::var_os("VIRTUAL_ENV").is_none() {
        if let Ok(abs) = std::fs::canonicalize(".venv") {
            std::env::set_var("VIRTUAL_ENV", abs);
        }
    }
}

/// Runs `f` with the embedded interpreter, set up as the bridge needs it (`MUJOCO_GL`,
/// `VIRTUAL_ENV` and the venv on `sys.path`). Use this rather than `Python::attach` for the
/// first Python call of a process.
pub fn with_python<R>(f: impl for<'py> FnOnce(Python<'py>) -> R) -> Result<R> {
    setup_environment();
    Python::attach(|py| {
        module(py)?;
        Ok(f(py))
    })
}

/// The bridge module, loaded once per process.
fn module(py: Python<'_>) -> Result<Bound<'_, PyModule>> {
    let m = MODULE.get_or_init(py, || {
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

/// Splits a bridge id into the Python side's `(kind, name)`.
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
            } else if crate::DMC_IDS.contains(&id) {
                ("dmc", rest.to_string(), false)
            } else {
                return None;
            }
        }
        _ => return None,
    })
}

/// An env living in the embedded Python.
pub struct GymEnv {
    id: String,
    handle: Py<PyAny>,
    obs_space: ObservationSpace,
    act_space: BoxSpace,
    limit: Option<usize>,
    t: usize,
    live: bool,
    closed: bool,
}

/// Builds a bridge env (see [`crate::make`] for the ids).
pub fn make(id: &str, opts: &EnvOptions) -> Result<Box<dyn Env>> {
    Ok(Box::new(GymEnv::new(id, opts)?))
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
        setup_environment();
        Python::attach(|py| {
            let m = module(py)?;
            let err = |e: PyErr| {
                EnvError::Traits(Error::Env {
                    env: id.to_string(),
                    step: 0,
                    message: py_message(py, &e),
                })
            };
            let h = m
                .getattr("make")
                .and_then(|f| {
                    f.call1((
                        kind,
                        name.as_str(),
                        opts.obs.has_state(),
                        opts.obs.has_pixels(),
                        opts.height,
                        opts.width,
                        opts.action_repeat,
                        distract,
                        frames,
                    ))
                })
                .map_err(err)?;
            let low: PyReadonlyArray1<'_, f32> = h
                .getattr("act_low")
                .and_then(|v| v.extract().map_err(Into::into))
                .map_err(err)?;
            let high: PyReadonlyArray1<'_, f32> = h
                .getattr("act_high")
                .and_then(|v| v.extract().map_err(Into::into))
                .map_err(err)?;
            let act_space = BoxSpace::new(low.as_array().to_vec(), high.as_array().to_vec())?;
            let obs_dim: usize = h
                .getattr("obs_dim")
                .and_then(|v| v.extract())
                .map_err(err)?;
            let py_limit: Option<usize> =
                h.getattr("limit").and_then(|v| v.extract()).map_err(err)?;
            let limit = opts.max_episode_steps.or(py_limit);
            let state = opts
                .obs
                .has_state()
                .then(|| BoxSpace::uniform(obs_dim, f32::NEG_INFINITY, f32::INFINITY))
                .transpose()?;
            let pixels = opts.obs.has_pixels().then_some(PixelSpace {
                height: opts.height,
                width: opts.width,
                channels: 3,
            });
            Ok(Self {
                id: id.to_string(),
                handle: h.unbind(),
                obs_space: ObservationSpace { state, pixels },
                act_space,
                limit,
                t: 0,
                live: false,
                closed: false,
            })
        })
    }

    fn error(&self, message: String) -> Error {
        Error::Env {
            env: self.id.clone(),
            step: self.t,
            message,
        }
    }

    fn convert(
        &self,
        state: Option<PyReadonlyArray1<'_, f32>>,
        pixels: Option<PyReadonlyArray3<'_, u8>>,
    ) -> girl_traits::Result<Observation> {
        let state = match state {
            Some(a) => Some(a.as_array().to_vec()),
            None => None,
        };
        if let (Some(s), Some(b)) = (&state, &self.obs_space.state) {
            if s.len() != b.dim() {
                return Err(self.error(format!(
                    "observation has {} entries, the space says {}",
                    s.len(),
                    b.dim()
                )));
            }
        }
        let pixels = match (pixels, self.obs_space.pixels) {
            (Some(p), Some(space)) => {
                let shape = p.shape().to_vec();
                if shape != [space.height, space.width, 3] {
                    return Err(self.error(format!(
                        "frame of shape {shape:?}, expected [{}, {}, 3]",
                        space.height, space.width
                    )));
                }
                Some(Image {
                    space,
                    data: p.as_array().iter().copied().collect(),
                })
            }
            (None, None) => None,
            _ => return Err(self.error("the frame and the observation space disagree".into())),
        };
        Ok(Observation { state, pixels })
    }

    /// For distractor DMC tasks: which pixels of the last frame were background (MuJoCo's
    /// segmentation: no geom, or the floor) and so were replaced by the distractor.
    pub fn background_mask(&self) -> Option<Vec<bool>> {
        Python::attach(|py| {
            let m = self.handle.bind(py).getattr("last_mask").ok()?;
            let a: numpy::PyReadonlyArray2<'_, bool> = m.extract().ok()?;
            Some(a.as_array().iter().copied().collect())
        })
    }

    /// Closes the Python env; later calls are errors naming the env.
    pub fn close(&mut self) {
        if !self.closed {
            Python::attach(|py| {
                let _ = self.handle.bind(py).call_method0("close");
            });
            self.closed = true;
            self.live = false;
        }
    }
}

impl Drop for GymEnv {
    fn drop(&mut self) {
        self.close();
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
            return Err(self.error("the Python env was closed".into()));
        }
        self.t = 0;
        let (obs, success) = Python::attach(|py| {
            let r = self
                .handle
                .bind(py)
                .call_method1("reset", (seed,))
                .map_err(|e| self.error(py_message(py, &e)))?;
            type Out<'py> = (
                Option<PyReadonlyArray1<'py, f32>>,
                Option<PyReadonlyArray3<'py, u8>>,
                Option<bool>,
            );
            let (s, p, ok): Out<'_> = r
                .extract()
                .map_err(|e: PyErr| self.error(py_message(py, &e)))?;
            Ok::<_, Error>((self.convert(s, p)?, ok))
        })?;
        check_finite_step(&self.id, 0, obs.state.as_deref(), 0.0)?;
        self.live = true;
        Ok((
            obs,
            Info {
                success,
                ..Info::default()
            },
        ))
    }

    fn step(&mut self, action: &[f32]) -> girl_traits::Result<Step> {
        if self.closed {
            return Err(self.error("the Python env was closed".into()));
        }
        if !self.live {
            return Err(Error::NeedsReset {
                env: self.id.clone(),
            });
        }
        let a = self.act_space.clip_action(&self.id, action)?;
        let step = self.t + 1;
        let (obs, reward, terminated, mut truncated, success) = Python::attach(|py| {
            let arr = numpy::PyArray1::from_vec(py, a);
            let r = self
                .handle
                .bind(py)
                .call_method1("step", (arr,))
                .map_err(|e| Error::Env {
                    env: self.id.clone(),
                    step,
                    message: py_message(py, &e),
                })?;
            type Out<'py> = (
                Option<PyReadonlyArray1<'py, f32>>,
                Option<PyReadonlyArray3<'py, u8>>,
                f64,
                bool,
                bool,
                Option<bool>,
            );
            let (s, p, rew, term, trunc, ok): Out<'_> =
                r.extract().map_err(|e: PyErr| Error::Env {
                    env: self.id.clone(),
                    step,
                    message: py_message(py, &e),
                })?;
            Ok::<_, Error>((self.convert(s, p)?, rew, term, trunc, ok))
        })?;
        self.t = step;
        if let Err(e) = check_finite_step(&self.id, step, obs.state.as_deref(), reward) {
            self.live = false;
            return Err(e);
        }
        if let Some(l) = self.limit {
            if self.t >= l && !terminated {
                truncated = true;
            }
        }
        self.live = !(terminated || truncated);
        Ok(Step {
            obs,
            reward,
            terminated,
            truncated,
            info: Info {
                success,
                ..Info::default()
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        assert_eq!(parse("dmc/nope"), None);
        assert_eq!(parse("mt10/nope-v3"), None);
    }
}
