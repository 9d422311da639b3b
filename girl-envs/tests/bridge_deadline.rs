//! The bridge's per-call deadline and its re-entrancy check. In its own test binary (its own
//! process): a call past its deadline keeps the one Python thread busy until it returns, which
//! would fail unrelated bridge tests running beside it.
#![cfg(feature = "gymnasium")]

use std::sync::Mutex;
use std::time::{Duration, Instant};

use girl_envs::{make, EnvOptions};
use girl_traits::Error;

/// Registers `GirlSleepy-v0`, whose first `step` in the process sleeps `SLEEP` seconds.
fn register_sleepy() {
    girl_envs::gym::with_python(|py| {
        py.run(
            c"
import time, gymnasium as gym, numpy as np
class Sleepy(gym.Env):
    slept = False
    def __init__(self):
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.t = 0
    def reset(self, seed=None, options=None):
        super().reset(seed=seed); self.t = 0
        return np.zeros(3, np.float32), {}
    def step(self, a):
        if not Sleepy.slept:
            Sleepy.slept = True
            time.sleep(4.0)
        self.t += 1
        return np.full(3, 0.5, np.float32), 1.0, False, False, {}
if 'GirlSleepy-v0' not in gym.registry:
    gym.register('GirlSleepy-v0', entry_point=Sleepy)
",
            None,
            None,
        )
        .expect("registering the test env");
    })
    .expect("the bridge loads");
}

/// The two tests that use Python run one after the other: the hung call would fail the other.
static SERIAL: Mutex<()> = Mutex::new(());

fn env_message(e: Error) -> String {
    match e {
        Error::Env { env, message, .. } => format!("{env}: {message}"),
        other => panic!("expected Error::Env, got {other:?}"),
    }
}

#[test]
fn a_hung_step_is_an_error_naming_the_call_and_the_bridge_recovers_when_it_returns() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    register_sleepy();
    let opts = EnvOptions {
        bridge_timeout_s: Some(0.5),
        ..EnvOptions::default()
    };
    let mut env = make("gym/GirlSleepy-v0", &opts).unwrap();
    let mut other = make("gym/GirlSleepy-v0", &opts).unwrap();
    env.reset(Some(0)).unwrap();
    other.reset(Some(1)).unwrap();

    // the first step sleeps 4 s: an error after about the deadline, naming env and call
    let t = Instant::now();
    let m = env_message(env.step(&[0.0]).unwrap_err());
    let waited = t.elapsed();
    assert!(m.starts_with("gym/GirlSleepy-v0: `step` of gym/GirlSleepy-v0 did not return within its deadline of 0.5 s"), "{m}");
    assert!(
        waited >= Duration::from_millis(450) && waited < Duration::from_secs(3),
        "{waited:?}"
    );

    // while it is still running, other calls fail at once instead of queueing behind it
    let t = Instant::now();
    let m = env_message(other.step(&[0.0]).unwrap_err());
    assert!(
        t.elapsed() < Duration::from_millis(400),
        "{:?}",
        t.elapsed()
    );
    assert!(
        m.contains("`step` not started") && m.contains("still inside `step` of gym/GirlSleepy-v0"),
        "{m}"
    );

    // the timed-out env needs a reset: its Python state may have moved
    assert!(matches!(
        env.step(&[0.0]),
        Err(Error::NeedsReset { .. }) | Err(Error::Env { .. })
    ));

    // once the sleeping call returns, the thread serves calls again
    let t = Instant::now();
    loop {
        match other.reset(Some(2)) {
            Ok(_) => break,
            Err(e) => {
                let m = env_message(e);
                assert!(m.contains("still inside"), "{m}");
                assert!(
                    t.elapsed() < Duration::from_secs(20),
                    "the bridge did not recover"
                );
                std::thread::sleep(Duration::from_millis(100));
            }
        }
    }
    let s = other.step(&[0.0]).unwrap();
    assert_eq!(s.reward, 1.0);
    env.reset(Some(3)).unwrap();
    assert_eq!(env.step(&[0.0]).unwrap().reward, 1.0);
}

#[test]
fn a_bridge_call_from_inside_a_bridge_call_is_an_error_not_a_deadlock() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    register_sleepy();
    let t = Instant::now();
    let inner = girl_envs::gym::with_python(|_py| girl_envs::gym::with_python(|_py| 7))
        .expect("the outer call runs");
    let m = match inner {
        Err(girl_envs::EnvError::Traits(e)) => env_message(e),
        other => panic!("expected a typed error, got {other:?}"),
    };
    assert!(
        m.contains("not re-entrant") && m.contains("`with_python`"),
        "{m}"
    );
    // an env built inside a bridge call fails the same way
    let built = girl_envs::gym::with_python(|_py| {
        make("gym/GirlSleepy-v0", &EnvOptions::default()).map(|_| ())
    })
    .expect("the outer call runs");
    assert!(built.is_err());
    assert!(t.elapsed() < Duration::from_secs(30));
}

#[test]
fn a_bad_deadline_is_refused_before_python_is_touched() {
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e7] {
        let opts = EnvOptions {
            bridge_timeout_s: Some(bad),
            ..EnvOptions::default()
        };
        let e = make("gym/GirlSleepy-v0", &opts).err().expect("refused");
        assert!(e.to_string().contains("bridge_timeout_s"), "{e}");
    }
}
