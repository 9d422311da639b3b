//! # girl-envs
//!
//! Environments for GIRL behind [`girl_traits::Env`]:
//!
//! * **native tasks** on rapier3d (always built): `native/reacher` (dense reward),
//!   `native/acrobot-swingup-sparse`, `native/cheetah-run`, `native/finger-turn(-hard)`, and
//!   the manipulation suite `native/reach`, `native/push`, `native/drawer`,
//!   `native/drawer-close` — state observations, or RGB frames from a parry3d ray-cast
//!   camera (64×64 by default, row 0 at the top) with optional distractor backgrounds;
//!   seeded and bit-for-bit deterministic;
//! * the **gymnasium bridge** (feature `gymnasium`): DMC, the distractor DMC variants,
//!   Adroit and Meta-World MT10 through an embedded Python.
//!
//! ```
//! use girl_envs::{make, EnvOptions};
//! let mut env = make("native/cheetah-run", &EnvOptions::pixels())?;
//! let (obs, _) = env.reset(Some(7))?;
//! let frame = obs.pixels.unwrap();
//! assert_eq!((frame.space.height, frame.space.width, frame.space.channels), (64, 64, 3));
//! let step = env.step(&[0.0; 6])?;
//! assert!(step.reward >= 0.0);
//! # Ok::<(), girl_envs::EnvError>(())
//! ```
//!
//! Observation, action, reward and episode length of every task: `docs/girl-envs.md`.

pub mod background;
pub mod doctor;
mod error;
#[cfg(feature = "gymnasium")]
pub mod gym;
pub mod native;
mod options;
mod registry;
pub mod render;

pub use doctor::{doctor, DoctorReport};
pub use error::{EnvError, Result};
pub use native::NativeEnv;
pub use options::{default_bridge_timeout, Distractor, EnvOptions, ObsMode, BRIDGE_TIMEOUT_VAR};
pub use registry::{
    known_ids, make, make_native, make_vec, native_task, suite, BoxedEnv, Suite, ADROIT_IDS,
    DMC_DISTRACTOR_IDS, DMC_IDS, MT10_IDS, NATIVE_IDS, SUITES,
};
