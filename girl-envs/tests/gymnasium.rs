//! The gymnasium bridge. Needs `bash scripts/setup-python.sh` and
//! `VIRTUAL_ENV=$PWD/.venv cargo test -p girl-envs --features gymnasium`.
#![cfg(feature = "gymnasium")]

use girl_envs::gym::GymEnv;
use girl_envs::{make, suite, BoxedEnv, EnvError, EnvOptions, ObsMode, MT10_IDS};
use girl_traits::{testing::check_env, Env, Error};

/// Registers `GirlEcho-v0`: observations with awkward float32 values, and a NaN reward at
/// step 3 when `nan_at=3`.
fn register_echo() {
    girl_envs::gym::with_python(|py| {
        py.run(
            c"
import gymnasium as gym, numpy as np
class Echo(gym.Env):
    def __init__(self, nan_at=-1):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (5,), np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.nan_at, self.t = nan_at, 0
    def obs(self):
        return np.array([1.0 / 3.0, -0.0, 1e-38, 3.4e38, self.t + 0.1], dtype=np.float64)
    def reset(self, seed=None, options=None):
        super().reset(seed=seed); self.t = 0
        return self.obs(), {}
    def step(self, a):
        self.t += 1
        self.last_action = np.array(a)
        r = float('nan') if self.t == self.nan_at else float(a[0])
        return self.obs(), r, False, self.t >= 10, {}
if 'GirlEcho-v0' not in gym.registry:
    gym.register('GirlEcho-v0', entry_point=Echo)
    gym.register('GirlNan-v0', entry_point=lambda: Echo(nan_at=3))
",
            None,
            None,
        )
        .expect("registering the test envs");
    })
    .expect("the bridge loads");
}

#[test]
fn observations_round_trip_exactly_and_actions_are_clipped() {
    register_echo();
    let mut env = make("gym/GirlEcho-v0", &EnvOptions::default()).unwrap();
    let (o, _) = env.reset(Some(0)).unwrap();
    let want = [1.0f64 / 3.0, -0.0, 1e-38, 3.4e38, 0.1].map(|v| (v as f32).to_bits());
    assert_eq!(
        o.state
            .unwrap()
            .iter()
            .map(|v| v.to_bits())
            .collect::<Vec<_>>(),
        want
    );
    // Out of bounds: clipped to 1.0 before Python sees it (the reward echoes a[0]).
    let s = env.step(&[5.0, -5.0]).unwrap();
    assert_eq!(s.reward, 1.0);
    assert!(matches!(env.step(&[0.0]), Err(Error::Shape { .. })));
    assert!(matches!(
        env.step(&[f32::NAN, 0.0]),
        Err(Error::NonFinite { .. })
    ));
    check_env(
        || BoxedEnv(make("gym/GirlEcho-v0", &EnvOptions::default()).unwrap()),
        2,
    )
    .unwrap();
}

#[test]
fn nan_rewards_and_python_exceptions_are_typed_errors_naming_env_and_step() {
    register_echo();
    let mut env = make("gym/GirlNan-v0", &EnvOptions::default()).unwrap();
    env.reset(Some(0)).unwrap();
    env.step(&[0.0, 0.0]).unwrap();
    env.step(&[0.0, 0.0]).unwrap();
    match env.step(&[0.0, 0.0]) {
        Err(Error::Env { env, step, .. }) => {
            assert_eq!((env.as_str(), step), ("gym/GirlNan-v0", 3))
        }
        other => panic!("expected Error::Env, got {other:?}"),
    }
    match make("gym/NoSuchEnv-v0", &EnvOptions::default()) {
        Err(EnvError::Traits(Error::Env { env, message, .. })) => {
            assert_eq!(env, "gym/NoSuchEnv-v0");
            assert!(message.contains("NoSuchEnv"), "{message}");
        }
        Err(e) => panic!("wrong error {e}"),
        Ok(_) => panic!("made a nonexistent env"),
    }
    // not of the dmc/DOMAIN-TASK shape: refused before Python (walker-fly has the shape, and
    // Python refuses it, see any_dmc_suite_task_builds_by_id_...)
    assert!(matches!(
        make("dmc/walkerfly", &EnvOptions::default()),
        Err(EnvError::UnknownEnv { .. })
    ));
    let mut closed = GymEnv::new("gym/GirlEcho-v0", &EnvOptions::default()).unwrap();
    closed.close();
    assert!(matches!(closed.reset(Some(0)), Err(Error::Env { .. })));
}

#[test]
fn any_dmc_suite_task_builds_by_id_and_unknown_ones_name_the_domain_s_tasks() {
    // state sizes from dm_control's suite: walker 24, cartpole 5, ball_in_cup 8
    for (id, dim, act) in [
        ("dmc/walker-walk", 24, 6),
        ("dmc/cartpole-swingup", 5, 1),
        ("dmc/ball_in_cup-catch", 8, 2),
        ("gym/dm_control/walker-walk-v0", 24, 6),
    ] {
        let mut env = make(id, &EnvOptions::default()).unwrap_or_else(|e| panic!("{id}: {e}"));
        assert_eq!(
            env.observation_space().state.as_ref().unwrap().dim(),
            dim,
            "{id}"
        );
        assert_eq!(env.action_space().dim(), act, "{id}");
        env.reset(Some(0)).unwrap();
        env.step(&vec![0.0; act]).unwrap();
    }
    let e = make("dmc/walker-fly", &EnvOptions::default())
        .err()
        .unwrap();
    let m = e.to_string();
    assert!(
        m.contains("not a DeepMind Control suite task") && m.contains("walker-walk"),
        "{m}"
    );
    assert!(matches!(
        make("dmc/Walker-Walk", &EnvOptions::default()),
        Err(EnvError::UnknownEnv { .. })
    ));
}

#[test]
fn dmc_cheetah_run_state_and_pixels_with_action_repeat() {
    let opts = EnvOptions {
        action_repeat: 2,
        max_episode_steps: Some(5),
        ..EnvOptions::default()
    };
    check_env(|| BoxedEnv(make("dmc/cheetah-run", &opts).unwrap()), 1).unwrap();
    let env = make(
        "dmc/cheetah-run",
        &EnvOptions {
            action_repeat: 2,
            ..EnvOptions::default()
        },
    )
    .unwrap();
    assert_eq!(env.max_episode_steps(), Some(500));
    assert_eq!(env.observation_space().state.as_ref().unwrap().dim(), 17);
    let mut px = make("dmc/cheetah-run", &EnvOptions::paper_pixels()).unwrap();
    let (o, _) = px.reset(Some(1)).unwrap();
    let img = o.pixels.unwrap();
    assert_eq!(img.data.len(), 64 * 64 * 3);
    // The floor is at the bottom of DMC's side camera: the bottom rows differ from the top rows.
    let row_mean = |r: usize| {
        img.data[r * 64 * 3..(r + 1) * 64 * 3]
            .iter()
            .map(|v| f64::from(*v))
            .sum::<f64>()
    };
    assert_ne!(row_mean(0), row_mean(63));
    px.step(&[0.0; 6]).unwrap();
    // seeds of 2³² and above (the trainer's held-out episodes) are folded, not rejected, and
    // stay reproducible
    let mut a = make("dmc/cheetah-run", &EnvOptions::default()).unwrap();
    let big = u64::MAX / 2 + 7;
    let (o1, _) = a.reset(Some(big)).unwrap();
    let (o2, _) = a.reset(Some(big)).unwrap();
    assert_eq!(o1.state, o2.state);
    let (o3, _) = a.reset(Some(big + 1)).unwrap();
    assert_ne!(o1.state, o3.state);
}

#[test]
fn distractor_frames_differ_only_in_background_pixels() {
    let opts = EnvOptions {
        obs: ObsMode::Pixels,
        ..EnvOptions::default()
    };
    let mut plain = GymEnv::new("dmc/cheetah-run", &opts).unwrap();
    let mut noisy = GymEnv::new("dmc/Cheetah-Run-D", &opts).unwrap();
    let (a, _) = plain.reset(Some(3)).unwrap();
    let (b, _) = noisy.reset(Some(3)).unwrap();
    let mask = noisy.background_mask().expect("mask");
    let (a, b) = (a.pixels.unwrap().data, b.pixels.unwrap().data);
    let mut bg_changed = 0;
    for p in 0..64 * 64 {
        if mask[p] {
            bg_changed += usize::from(a[p * 3..p * 3 + 3] != b[p * 3..p * 3 + 3]);
        } else {
            assert_eq!(
                a[p * 3..p * 3 + 3],
                b[p * 3..p * 3 + 3],
                "foreground pixel {p} changed"
            );
        }
    }
    assert!(
        bg_changed > 100,
        "only {bg_changed} background pixels changed"
    );
    assert!(mask.iter().any(|m| !m), "the cheetah is in view");
}

#[test]
fn mt10_constructs_all_ten_tasks_and_steps_them() {
    let s = suite("mt10").unwrap();
    assert_eq!(s.tasks, MT10_IDS);
    for (i, id) in MT10_IDS.iter().enumerate() {
        let mut env = s
            .make(i, &EnvOptions::default())
            .unwrap_or_else(|e| panic!("{id}: {e}"));
        assert_eq!(env.max_episode_steps(), Some(500));
        assert_eq!(
            env.observation_space().state.as_ref().unwrap().dim(),
            39,
            "{id}"
        );
        env.reset(Some(i as u64)).unwrap();
        for _ in 0..3 {
            let st = env.step(&[0.1, -0.1, 0.1, 0.0]).unwrap();
            assert!(st.info.success.is_some(), "{id}: no success flag");
        }
    }
}

#[test]
fn adroit_tasks_construct_and_step() {
    for id in ["adroit/door", "adroit/hammer", "adroit/pen"] {
        let mut env = make(id, &EnvOptions::default()).unwrap_or_else(|e| panic!("{id}: {e}"));
        env.reset(Some(0)).unwrap();
        let a = vec![0.0; env.action_space().dim()];
        env.step(&a).unwrap();
    }
}

#[test]
fn doctor_sees_the_venv() {
    let r = girl_envs::doctor();
    println!("{r}");
    assert!(r.bridge_compiled);
    assert!(r.python.is_some(), "{r}");
    assert!(r.gl_backend().is_some(), "{r}");
}

#[test]
fn every_paper_dmc_task_and_distractor_variant_constructs_and_steps() {
    for id in girl_envs::DMC_IDS {
        let mut env = make(id, &EnvOptions::default()).unwrap_or_else(|e| panic!("{id}: {e}"));
        env.reset(Some(0)).unwrap();
        env.step(&vec![0.0; env.action_space().dim()]).unwrap();
    }
    for id in girl_envs::DMC_DISTRACTOR_IDS {
        let mut env = make(
            id,
            &EnvOptions {
                obs: ObsMode::Pixels,
                ..EnvOptions::default()
            },
        )
        .unwrap_or_else(|e| panic!("{id}: {e}"));
        env.reset(Some(0)).unwrap();
        let s = env.step(&vec![0.0; env.action_space().dim()]).unwrap();
        assert_eq!(s.obs.pixels.unwrap().data.len(), 64 * 64 * 3);
    }
    assert!(
        make("dmc/Cheetah-Run-D", &EnvOptions::default()).is_err(),
        "a distractor task needs pixels"
    );
}
