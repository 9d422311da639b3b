//! The registry: env ids → envs, and the multi-task suites.

use girl_traits::{BoxSpace, Env, Info, Observation, ObservationSpace, Step, VecEnv};

use crate::native::{
    Acrobot, Cheetah, Finger, Manipulation, ManipulationTask, NativeEnv, Reacher, Task,
};
use crate::{EnvError, EnvOptions, Result};

/// Every native id, in the order `make`'s error lists them.
pub const NATIVE_IDS: [&str; 9] = [
    "native/reacher",
    "native/acrobot-swingup-sparse",
    "native/cheetah-run",
    "native/finger-turn",
    "native/finger-turn-hard",
    "native/reach",
    "native/push",
    "native/drawer",
    "native/drawer-close",
];

/// The paper's DMC task names as bridge ids (feature `gymnasium`).
pub const DMC_IDS: [&str; 5] = [
    "dmc/cheetah-run",
    "dmc/humanoid-walk",
    "dmc/dog-run",
    "dmc/acrobot-swingup_sparse",
    "dmc/finger-turn_hard",
];
/// The distractor variants of the paper (feature `gymnasium`).
pub const DMC_DISTRACTOR_IDS: [&str; 3] =
    ["dmc/Cheetah-Run-D", "dmc/Humanoid-Walk-D", "dmc/Dog-Run-D"];
/// Adroit through gymnasium-robotics (feature `gymnasium`).
pub const ADROIT_IDS: [&str; 3] = ["adroit/door", "adroit/hammer", "adroit/pen"];
/// Meta-World MT10's ten v3 tasks, in MT10's task-index order (feature `gymnasium`).
pub const MT10_IDS: [&str; 10] = [
    "mt10/reach-v3",
    "mt10/push-v3",
    "mt10/pick-place-v3",
    "mt10/door-open-v3",
    "mt10/drawer-open-v3",
    "mt10/drawer-close-v3",
    "mt10/button-press-topdown-v3",
    "mt10/peg-insert-side-v3",
    "mt10/window-open-v3",
    "mt10/window-close-v3",
];

/// The native task for an id, if there is one.
pub fn native_task(id: &str) -> Option<Box<dyn Task>> {
    Some(match id {
        "native/reacher" => Box::new(Reacher::default()),
        "native/acrobot-swingup-sparse" => Box::new(Acrobot::default()),
        "native/cheetah-run" => Box::new(Cheetah::default()),
        "native/finger-turn" => Box::new(Finger::new(false)),
        "native/finger-turn-hard" => Box::new(Finger::new(true)),
        _ => {
            let t = ManipulationTask::ALL.into_iter().find(|t| t.id() == id)?;
            Box::new(Manipulation::new(t))
        }
    })
}

/// Every id `make` accepts in this build; `gym/<id>` stands for any gymnasium id.
pub fn known_ids() -> Vec<String> {
    let mut v: Vec<String> = NATIVE_IDS.iter().map(|s| (*s).to_string()).collect();
    v.push("debug/line".into());
    if cfg!(feature = "gymnasium") {
        for s in DMC_IDS
            .iter()
            .chain(&DMC_DISTRACTOR_IDS)
            .chain(&ADROIT_IDS)
            .chain(&MT10_IDS)
        {
            v.push((*s).to_string());
        }
        v.push("dmc/<domain>-<task> (any dm_control suite task)".into());
        v.push("gym/<any gymnasium id>".into());
    }
    v
}

fn is_bridge_id(id: &str) -> bool {
    ["gym/", "dmc/", "adroit/", "mt10/"]
        .iter()
        .any(|p| id.starts_with(p))
}

/// A native env, concretely typed (for frames, masks and the task state).
pub fn make_native(id: &str, opts: &EnvOptions) -> Result<NativeEnv> {
    let task = native_task(id).ok_or_else(|| EnvError::UnknownEnv {
        id: id.to_string(),
        known: known_ids(),
    })?;
    NativeEnv::new(task, opts)
}

/// Builds the env named `id` with `opts`.
///
/// Native ids (`native/...`) always work; `dmc/...`, `adroit/...`, `mt10/...` and
/// `gym/<gymnasium id>` need the `gymnasium` feature. An unknown id is
/// [`EnvError::UnknownEnv`], listing the known ones.
///
/// ```
/// use girl_envs::{make, EnvOptions};
/// let mut env = make("native/reacher", &EnvOptions::default())?;
/// let (obs, _) = env.reset(Some(0))?;
/// assert_eq!(obs.state.unwrap().len(), 10);
/// assert!(make("native/nope", &EnvOptions::default()).is_err());
/// # Ok::<(), girl_envs::EnvError>(())
/// ```
pub fn make(id: &str, opts: &EnvOptions) -> Result<Box<dyn Env>> {
    if id == "debug/line" {
        // girl-traits' contract env (`x ← clip(x + 0.1a)`, reward −|x|): the smallest task on
        // which an agent must beat a random policy, for debugging learners
        return Ok(Box::new(girl_traits::LineEnv::new(
            opts.obs != crate::ObsMode::State,
        )));
    }
    if id.starts_with("native/") {
        return Ok(Box::new(make_native(id, opts)?));
    }
    if is_bridge_id(id) {
        #[cfg(feature = "gymnasium")]
        {
            return crate::gym::make(id, opts);
        }
        #[cfg(not(feature = "gymnasium"))]
        {
            return Err(EnvError::FeatureDisabled { id: id.to_string() });
        }
    }
    Err(EnvError::UnknownEnv {
        id: id.to_string(),
        known: known_ids(),
    })
}

/// A boxed env that is itself an [`Env`] (so that [`VecEnv`] and
/// [`girl_traits::testing::check_env`] take what [`make`] returns).
pub struct BoxedEnv(pub Box<dyn Env>);

impl Env for BoxedEnv {
    fn id(&self) -> &str {
        self.0.id()
    }
    fn observation_space(&self) -> &ObservationSpace {
        self.0.observation_space()
    }
    fn action_space(&self) -> &BoxSpace {
        self.0.action_space()
    }
    fn max_episode_steps(&self) -> Option<usize> {
        self.0.max_episode_steps()
    }
    fn reset(&mut self, seed: Option<u64>) -> girl_traits::Result<(Observation, Info)> {
        self.0.reset(seed)
    }
    fn step(&mut self, action: &[f32]) -> girl_traits::Result<Step> {
        self.0.step(action)
    }
}

/// `n` copies of env `id` stepped together (reset seeds `seed + i`, same-step auto-reset).
pub fn make_vec(id: &str, n: usize, opts: &EnvOptions) -> Result<VecEnv<BoxedEnv>> {
    let envs = (0..n)
        .map(|_| make(id, opts).map(BoxedEnv))
        .collect::<Result<Vec<_>>>()?;
    Ok(VecEnv::new(envs)?)
}

/// A multi-task suite: task ids in task-index order (the index is what one-hot task
/// conditioning uses).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Suite {
    /// The suite's name.
    pub name: String,
    /// Task ids, index = position.
    pub tasks: Vec<String>,
}

impl Suite {
    /// The number of tasks.
    pub fn len(&self) -> usize {
        self.tasks.len()
    }

    /// Whether the suite has no tasks (never, for the built-in suites).
    pub fn is_empty(&self) -> bool {
        self.tasks.is_empty()
    }

    /// The task index of an id.
    pub fn index_of(&self, id: &str) -> Option<usize> {
        self.tasks.iter().position(|t| t == id)
    }

    /// Builds task `index`.
    pub fn make(&self, index: usize, opts: &EnvOptions) -> Result<Box<dyn Env>> {
        let id = self
            .tasks
            .get(index)
            .ok_or(girl_traits::Error::TaskOutOfRange {
                task: index,
                tasks: self.len(),
            })?;
        make(id, opts)
    }

    /// The one-hot vector of task `index`.
    pub fn one_hot(&self, index: usize) -> Result<Vec<f32>> {
        if index >= self.len() {
            return Err(girl_traits::Error::TaskOutOfRange {
                task: index,
                tasks: self.len(),
            }
            .into());
        }
        let mut v = vec![0.0; self.len()];
        v[index] = 1.0;
        Ok(v)
    }
}

/// The suite names [`suite`] knows.
pub const SUITES: [&str; 6] = ["native", "native-control", "mt10", "dmc", "dmc-d", "adroit"];

/// A suite by name: `native` (the four manipulation tasks: reach, push, drawer, drawer-close),
/// `native-control` (reacher, acrobot, cheetah, finger), and the bridge suites `mt10`, `dmc`,
/// `dmc-d` and `adroit` (their envs need the `gymnasium` feature).
pub fn suite(name: &str) -> Result<Suite> {
    let tasks: Vec<&str> = match name {
        "native" => ManipulationTask::ALL.iter().map(|t| t.id()).collect(),
        "native-control" => vec![
            "native/reacher",
            "native/acrobot-swingup-sparse",
            "native/cheetah-run",
            "native/finger-turn",
        ],
        "mt10" => MT10_IDS.to_vec(),
        "dmc" => DMC_IDS.to_vec(),
        "dmc-d" => DMC_DISTRACTOR_IDS.to_vec(),
        "adroit" => ADROIT_IDS.to_vec(),
        _ => {
            return Err(EnvError::UnknownSuite {
                name: name.to_string(),
                known: SUITES.iter().map(|s| (*s).to_string()).collect(),
            })
        }
    };
    Ok(Suite {
        name: name.to_string(),
        tasks: tasks.into_iter().map(String::from).collect(),
    })
}
