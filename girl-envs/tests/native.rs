//! The native tasks against the Env contract, determinism, distractors and the registry.

use girl_envs::{
    make, make_native, make_vec, suite, BoxedEnv, Distractor, EnvError, EnvOptions, ObsMode,
    NATIVE_IDS,
};
use girl_traits::{testing::check_env, Env, Error};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn short(obs: ObsMode, steps: usize) -> EnvOptions {
    EnvOptions {
        obs,
        max_episode_steps: Some(steps),
        ..EnvOptions::default()
    }
}

#[test]
fn every_native_task_passes_check_env_with_states() {
    for id in NATIVE_IDS {
        // Full episodes for the short tasks, a cut time limit for the 1000-step ones.
        let opts = if id == "native/reacher"
            || id.contains("reach")
            || id.contains("push")
            || id.contains("drawer")
        {
            EnvOptions::default()
        } else {
            short(ObsMode::State, 120)
        };
        check_env(|| BoxedEnv(make(id, &opts).unwrap()), 2).unwrap_or_else(|e| panic!("{id}: {e}"));
    }
}

#[test]
fn every_native_task_passes_check_env_with_pixels_and_action_repeat() {
    for id in NATIVE_IDS {
        let opts = EnvOptions {
            obs: ObsMode::StatePixels,
            width: 32,
            height: 24,
            action_repeat: 2,
            max_episode_steps: Some(6),
            distractor: Distractor::Procedural { moving: true },
            bridge_timeout_s: None,
        };
        check_env(|| make_native(id, &opts).unwrap(), 2).unwrap_or_else(|e| panic!("{id}: {e}"));
    }
}

#[test]
fn the_default_time_limit_is_the_task_length_over_action_repeat() {
    let env = make(
        "native/cheetah-run",
        &EnvOptions {
            action_repeat: 3,
            ..EnvOptions::default()
        },
    )
    .unwrap();
    assert_eq!(env.max_episode_steps(), Some(334));
    let env = make("native/reacher", &EnvOptions::default()).unwrap();
    assert_eq!(env.max_episode_steps(), Some(50));
}

/// Bits of everything an episode produced, for bitwise comparison.
fn rollout_bits(env: &mut dyn Env, seed: u64, steps: usize) -> Vec<u64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 77);
    let (o, _) = env.reset(Some(seed)).unwrap();
    let mut bits: Vec<u64> = o
        .state
        .unwrap_or_default()
        .iter()
        .map(|v| u64::from(v.to_bits()))
        .collect();
    for _ in 0..steps {
        let a = env.action_space().sample(&mut rng);
        let s = env.step(&a).unwrap();
        bits.extend(s.obs.state.iter().flatten().map(|v| u64::from(v.to_bits())));
        if let Some(p) = &s.obs.pixels {
            bits.extend(p.data.iter().map(|b| u64::from(*b)));
        }
        bits.push(s.reward.to_bits());
        if s.done() {
            break;
        }
    }
    bits
}

#[test]
fn native_tasks_are_bit_for_bit_deterministic() {
    for id in NATIVE_IDS {
        let mut a = make(id, &EnvOptions::default()).unwrap();
        let mut b = make(id, &EnvOptions::default()).unwrap();
        // b runs another episode first: the seeded episode must not depend on history.
        rollout_bits(b.as_mut(), 5, 30);
        let ra = rollout_bits(a.as_mut(), 11, 60);
        let rb = rollout_bits(b.as_mut(), 11, 60);
        assert_eq!(ra, rb, "{id}: same seed, different bits");
        let rc = rollout_bits(a.as_mut(), 12, 60);
        assert_ne!(ra, rc, "{id}: different seeds gave identical episodes");
    }
}

#[test]
fn pixel_episodes_are_deterministic_too() {
    let opts = EnvOptions {
        obs: ObsMode::Pixels,
        width: 24,
        height: 24,
        distractor: Distractor::Procedural { moving: true },
        ..EnvOptions::default()
    };
    for id in ["native/cheetah-run", "native/push"] {
        let mut a = make(id, &opts).unwrap();
        let mut b = make(id, &opts).unwrap();
        assert_eq!(
            rollout_bits(a.as_mut(), 3, 10),
            rollout_bits(b.as_mut(), 3, 10),
            "{id}"
        );
    }
}

fn write_png(path: &std::path::Path, w: u32, h: u32, seed: u8) {
    let data: Vec<u8> = (0..w * h * 3)
        .map(|i| (i as u8).wrapping_mul(seed).wrapping_add(seed))
        .collect();
    let f = std::fs::File::create(path).unwrap();
    let mut enc = png::Encoder::new(std::io::BufWriter::new(f), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header().unwrap().write_image_data(&data).unwrap();
}

#[test]
fn distractor_frames_differ_only_in_background_pixels() {
    let dir = std::env::temp_dir().join(format!("girl-envs-distract-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    write_png(&dir.join("a.png"), 40, 30, 7);
    write_png(&dir.join("b.png"), 50, 50, 13);
    let distractors = [
        Distractor::Procedural { moving: true },
        Distractor::Images {
            paths: vec![dir.clone()],
            moving: true,
        },
    ];
    for id in [
        "native/cheetah-run",
        "native/reacher",
        "native/finger-turn",
        "native/drawer",
    ] {
        for d in &distractors {
            let plain = EnvOptions {
                obs: ObsMode::StatePixels,
                width: 32,
                height: 32,
                ..EnvOptions::default()
            };
            let noisy = EnvOptions {
                distractor: d.clone(),
                ..plain.clone()
            };
            let mut a = make_native(id, &plain).unwrap();
            let mut b = make_native(id, &noisy).unwrap();
            a.reset(Some(4)).unwrap();
            b.reset(Some(4)).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(9);
            let mut differing_bg = 0;
            for _ in 0..5 {
                let act = a.action_space().sample(&mut rng);
                let sa = a.step(&act).unwrap();
                let sb = b.step(&act).unwrap();
                assert_eq!(
                    sa.obs.state, sb.obs.state,
                    "{id}: a distractor changed the dynamics"
                );
                let (fa, fb) = (a.last_frame(), b.last_frame());
                assert_eq!(fa.background, fb.background);
                assert!(
                    fa.background.iter().any(|x| *x) && fa.background.iter().any(|x| !*x),
                    "{id}: no background or no body in view"
                );
                for p in 0..fa.background.len() {
                    let (pa, pb) = (&fa.rgb[p * 3..p * 3 + 3], &fb.rgb[p * 3..p * 3 + 3]);
                    if fa.background[p] {
                        differing_bg += usize::from(pa != pb);
                    } else {
                        assert_eq!(pa, pb, "{id}: foreground pixel {p} changed");
                    }
                }
            }
            assert!(differing_bg > 0, "{id}: the distractor changed nothing");
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn frames_are_the_right_way_up() {
    // The acrobot's target ball sits above the shoulder: its red pixels are in the top half.
    let mut env = make_native(
        "native/acrobot-swingup-sparse",
        &EnvOptions {
            obs: ObsMode::Pixels,
            ..EnvOptions::default()
        },
    )
    .unwrap();
    env.reset(Some(0)).unwrap();
    let f = env.last_frame();
    let red: Vec<usize> = (0..64 * 64)
        .filter(|p| f.rgb[p * 3] > 120 && f.rgb[p * 3 + 1] < 60 && f.rgb[p * 3 + 2] < 60)
        .map(|p| p / 64)
        .collect();
    assert!(!red.is_empty());
    assert!(red.iter().all(|r| *r < 32), "target rows {red:?}");
}

#[test]
fn bad_ids_and_bad_actions_are_typed_errors_and_out_of_bounds_actions_are_clipped() {
    match make("native/nope", &EnvOptions::default()) {
        Err(EnvError::UnknownEnv { id, known }) => {
            assert_eq!(id, "native/nope");
            assert!(known.iter().any(|k| k == "native/reacher"));
        }
        Err(e) => panic!("wrong error {e}"),
        Ok(_) => panic!("accepted a bad id"),
    }
    let msg = make("nonsense", &EnvOptions::default())
        .err()
        .unwrap()
        .to_string();
    assert!(msg.contains("native/cheetah-run"), "{msg}");
    #[cfg(not(feature = "gymnasium"))]
    assert!(matches!(
        make("dmc/cheetah-run", &EnvOptions::default()),
        Err(EnvError::FeatureDisabled { .. })
    ));

    let mut env = make("native/reacher", &EnvOptions::default()).unwrap();
    assert!(matches!(
        env.step(&[0.0, 0.0]),
        Err(Error::NeedsReset { .. })
    ));
    env.reset(Some(1)).unwrap();
    assert!(matches!(env.step(&[0.0]), Err(Error::Shape { .. })));
    assert!(matches!(
        env.step(&[f32::NAN, 0.0]),
        Err(Error::NonFinite { .. })
    ));
    let mut a = make("native/reacher", &EnvOptions::default()).unwrap();
    let mut b = make("native/reacher", &EnvOptions::default()).unwrap();
    a.reset(Some(2)).unwrap();
    b.reset(Some(2)).unwrap();
    let sa = a.step(&[7.0, -3.0]).unwrap();
    let sb = b.step(&[1.0, -1.0]).unwrap();
    assert_eq!(
        sa.obs, sb.obs,
        "an out-of-bounds action must act as its clipped value"
    );
    assert_eq!(sa.reward.to_bits(), sb.reward.to_bits());
}

#[test]
fn options_are_validated_when_an_env_is_made() {
    let bad = EnvOptions {
        action_repeat: 0,
        ..EnvOptions::default()
    };
    assert!(make("native/reacher", &bad).is_err());
    let missing = EnvOptions {
        distractor: Distractor::Images {
            paths: vec!["/nonexistent/frames".into()],
            moving: false,
        },
        ..EnvOptions::pixels()
    };
    assert!(matches!(
        make("native/reacher", &missing),
        Err(EnvError::Io { .. } | EnvError::Image { .. })
    ));
}

#[test]
fn the_native_suite_has_task_indices() {
    let s = suite("native").unwrap();
    assert_eq!(
        s.tasks,
        [
            "native/reach",
            "native/push",
            "native/drawer",
            "native/drawer-close"
        ]
    );
    assert_eq!(s.one_hot(2).unwrap(), vec![0.0, 0.0, 1.0, 0.0]);
    assert!(s.one_hot(4).is_err());
    assert!(s.make(9, &EnvOptions::default()).is_err());
    let mut dims = Vec::new();
    for i in 0..s.len() {
        let mut env = s.make(i, &EnvOptions::default()).unwrap();
        let (o, info) = env.reset(Some(0)).unwrap();
        assert_eq!(info.values["task_index"], i as f64);
        assert_eq!(s.index_of(env.id()), Some(i));
        dims.push((o.state.unwrap().len(), env.action_space().dim()));
        let st = env.step(&[0.1, 0.0, -0.1]).unwrap();
        assert!(st.info.success.is_some());
    }
    assert!(
        dims.iter().all(|d| *d == dims[0]),
        "one observation layout for all tasks: {dims:?}"
    );
    assert!(matches!(suite("nope"), Err(EnvError::UnknownSuite { .. })));
    assert_eq!(suite("mt10").unwrap().len(), 10);
}

#[test]
fn the_vector_form_auto_resets() {
    let mut v = make_vec("native/reacher", 3, &EnvOptions::default()).unwrap();
    let obs = v.reset(Some(0)).unwrap();
    assert_eq!(obs.len(), 3);
    assert_ne!(obs[0], obs[1], "env i is seeded with seed + i");
    let mut resets = 0;
    for _ in 0..50 {
        let s = v.step(&vec![vec![0.2, -0.2]; 3]).unwrap();
        resets += s.reset_obs.iter().filter(|o| o.is_some()).count();
    }
    assert_eq!(resets, 3, "each env ends its 50-step episode once");
}

/// A Jacobian-transpose controller solves the reacher: the dense reward is informative.
#[test]
fn a_simple_controller_solves_the_reacher_and_beats_random_actions() {
    let mut env = make("native/reacher", &EnvOptions::default()).unwrap();
    let (mut ctrl, mut rand_ret, mut successes) = (0.0, 0.0, 0);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for seed in 0..5 {
        let (o, _) = env.reset(Some(seed)).unwrap();
        let mut s = o.state.unwrap();
        let last = loop {
            // s = [cos q1, sin q1, cos q2, sin q2, tx, ty, w1, w2, dx, dy]
            let (q1, q2) = (s[1].atan2(s[0]), s[3].atan2(s[2]));
            let (l, a1, a12) = (0.12f32, q1, q1 + q2);
            // tip = l·(sin a1, −cos a1) + l·(sin a12, −cos a12)
            let j = [
                [l * a1.cos() + l * a12.cos(), l * a12.cos()],
                [l * a1.sin() + l * a12.sin(), l * a12.sin()],
            ];
            let (ex, ey) = (-s[8], -s[9]);
            let u1 = 100.0 * (j[0][0] * ex + j[1][0] * ey) - 0.3 * s[6];
            let u2 = 100.0 * (j[0][1] * ex + j[1][1] * ey) - 0.3 * s[7];
            let st = env.step(&[u1, u2]).unwrap();
            ctrl += st.reward;
            s = st.obs.state.clone().unwrap();
            if st.done() {
                break st.info.success;
            }
        };
        eprintln!(
            "seed {seed}: final distance {:?} success {last:?}",
            s[8].hypot(s[9])
        );
        successes += usize::from(last == Some(true));
        env.reset(Some(seed)).unwrap();
        loop {
            let st = env.step(&env.action_space().sample(&mut rng)).unwrap();
            rand_ret += st.reward;
            if st.done() {
                break;
            }
        }
    }
    eprintln!("ctrl {ctrl} rand {rand_ret}");
    assert!(
        ctrl > rand_ret * 0.5,
        "controller {ctrl} vs random {rand_ret}"
    );
    assert!(
        successes >= 3,
        "controller reached the target in {successes}/5 episodes"
    );
}

/// Drives the manipulation hand through waypoints with a proportional controller.
fn scripted(id: &str, seed: u64, waypoints: impl Fn(&[f32], usize) -> [f32; 3]) -> (f64, bool) {
    let mut env = make(id, &EnvOptions::default()).unwrap();
    let (o, _) = env.reset(Some(seed)).unwrap();
    let mut s = o.state.unwrap();
    let mut ret = 0.0;
    for t in 0.. {
        let w = waypoints(&s, t);
        let a: Vec<f32> = (0..3).map(|i| (w[i] - s[i]) * 20.0).collect();
        let st = env.step(&a).unwrap();
        ret += st.reward;
        s = st.obs.state.clone().unwrap();
        if st.done() {
            return (ret, st.info.success == Some(true));
        }
    }
    unreachable!()
}

#[test]
fn scripted_policies_solve_the_manipulation_tasks() {
    for seed in 0..3 {
        // reach: straight to the goal (state[10..13]).
        let (_, ok) = scripted("native/reach", seed, |s, _| [s[10], s[11], s[12]]);
        assert!(ok, "reach seed {seed}");
        // drawer: above the gap behind the handle bar, down, then pull towards +z.
        let (_, ok) = scripted("native/drawer", seed, |s, t| {
            let (hx, hz) = (s[6], s[8]);
            if t < 40 {
                [hx, 0.16, hz - 0.04]
            } else if t < 60 {
                [hx, 0.07, hz - 0.04]
            } else {
                [hx, 0.07, 0.1]
            }
        });
        assert!(ok, "drawer-open seed {seed}");
        // drawer-close: in front of the handle, push towards −z.
        let (_, ok) = scripted("native/drawer-close", seed, |s, t| {
            let (hx, hz) = (s[6], s[8]);
            if t < 40 {
                [hx, 0.07, hz + 0.05]
            } else {
                [hx, 0.07, -0.3]
            }
        });
        assert!(ok, "drawer-close seed {seed}");
        // push: behind the puck (away from the goal), then push through it to the goal.
        let (_, ok) = scripted("native/push", seed, |s, _| {
            let (hx, hy, hz, px, pz, gx, gz) = (s[0], s[1], s[2], s[3], s[5], s[10], s[12]);
            let (dx, dz) = (gx - px, gz - pz);
            let n = (dx * dx + dz * dz).sqrt().max(1e-6);
            let (ux, uz) = (dx / n, dz / n);
            let (bx, bz) = (px - 0.06 * ux, pz - 0.06 * uz);
            let off = ((hx - bx).powi(2) + (hz - bz).powi(2)).sqrt();
            if off > 0.02 && hy > 0.05 || off > 0.04 {
                // Get behind the puck from above.
                [bx, if off > 0.02 { 0.1 } else { 0.02 }, bz]
            } else {
                [bx + 0.05 * ux, 0.02, bz + 0.05 * uz]
            }
        });
        assert!(ok, "push seed {seed}");
    }
}
