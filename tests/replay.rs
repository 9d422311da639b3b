//! The replay: shapes, window sampling rules, capacity, memory budget, and exact resume from disk.

use girl::replay::{Replay, ReplayConfig, StepLayout, StepRecord};
use girl::Error;
use girl_traits::PixelSpace;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn layout() -> StepLayout {
    StepLayout {
        state_dim: 3,
        pixels: Some(PixelSpace {
            height: 2,
            width: 2,
            channels: 3,
        }),
        action_dim: 2,
        feature_dim: 4,
    }
}

fn cfg(capacity: usize) -> ReplayConfig {
    ReplayConfig {
        capacity,
        chunk_steps: 16,
        memory_budget: Some(1 << 30),
    }
}

/// Pushes step `g` of a stream of episodes of length 7; every field encodes `g`.
fn push(r: &mut Replay, g: u64) {
    let v = g as f32;
    let px = [(g % 251) as u8; 12];
    r.push(&StepRecord {
        state: Some(&[v, v + 0.5, -v]),
        pixels: Some(&px),
        action: &[v, 1.0],
        reward: v * 0.1,
        is_first: g % 7 == 0,
        is_terminal: g % 7 == 6,
        task: (g % 3) as u32,
        features: Some(&[v; 4]),
    })
    .unwrap();
}

fn tmpdir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("girl-replay-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn windows_are_consecutive_and_flag_their_first_step() {
    let mut r = Replay::new(layout(), cfg(100)).unwrap();
    for g in 0..250 {
        push(&mut r, g);
    }
    assert_eq!(r.len(), 100);
    let b = r.sample(8, 10, &mut ChaCha8Rng::seed_from_u64(0)).unwrap();
    assert_eq!(b.states.len(), 8 * 10 * 3);
    assert_eq!(b.pixels.len(), 8 * 10 * 12);
    for w in 0..8 {
        let g0 = b.states[w * 30] as u64;
        assert!(
            g0 >= 150 && g0 + 10 <= 250,
            "window outside the stored rows: {g0}"
        );
        for t in 0..10 {
            let i = w * 10 + t;
            let g = g0 + t as u64;
            assert_eq!(b.states[i * 3] as u64, g, "not consecutive");
            assert_eq!(b.actions[i * 2] as u64, g);
            assert_eq!(b.features[i * 4] as u64, g);
            assert_eq!(u64::from(b.pixels[i * 12]), g % 251);
            assert_eq!(b.tasks[i], (g % 3) as u32);
            let want_first = t == 0 || g % 7 == 0;
            assert_eq!(
                b.is_first[i] == 1.0,
                want_first,
                "episode boundary without a reset flag at {g}"
            );
            assert_eq!(b.is_terminal[i] == 1.0, g % 7 == 6);
        }
    }
}

/// The newest rows' states, across the ring's wrap, capped at what is stored.
#[test]
fn recent_states_are_the_newest_rows_oldest_first() {
    let mut r = Replay::new(layout(), cfg(100)).unwrap();
    assert!(r.recent_states(5).is_empty());
    for g in 0..250 {
        push(&mut r, g);
    }
    let s = r.recent_states(4);
    assert_eq!(s.len(), 4 * 3);
    for (i, g) in (246..250).enumerate() {
        assert_eq!(
            &s[i * 3..i * 3 + 3],
            &[g as f32, g as f32 + 0.5, -(g as f32)]
        );
    }
    let all = r.recent_states(1_000);
    assert_eq!(all.len(), 100 * 3, "at most the stored rows");
    assert_eq!(all[0], 150.0);
}

#[test]
fn bad_steps_and_budgets_are_errors() {
    let mut r = Replay::new(layout(), cfg(10)).unwrap();
    let bad_action = StepRecord {
        state: Some(&[0.0; 3]),
        pixels: Some(&[0; 12]),
        action: &[0.0],
        reward: 0.0,
        is_first: true,
        is_terminal: false,
        task: 0,
        features: Some(&[0.0; 4]),
    };
    assert!(r.push(&bad_action).is_err());
    let nan = StepRecord {
        action: &[f32::NAN, 0.0],
        ..bad_action
    };
    assert!(r.push(&nan).is_err());
    assert_eq!(r.len(), 0, "a rejected step must not be stored");
    assert!(matches!(
        r.sample(1, 1, &mut ChaCha8Rng::seed_from_u64(0)),
        Err(Error::NotEnoughData { .. })
    ));
    let huge = ReplayConfig {
        capacity: 2_000_000,
        chunk_steps: 16,
        memory_budget: Some(1 << 20),
    };
    match Replay::new(layout(), huge) {
        Err(Error::ReplayTooLarge { fits, .. }) => assert!(fits > 0 && fits < 2_000_000),
        other => panic!("expected ReplayTooLarge, got {other:?}"),
    }
}

/// The number of files in `dir` whose name starts with `prefix`.
fn files_named(dir: &std::path::Path, prefix: &str) -> usize {
    std::fs::read_dir(dir)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with(prefix)
        })
        .count()
}

#[test]
fn a_saved_replay_resumes_slot_for_slot() {
    for (cap, n) in [(100usize, 60u64), (100, 250), (40, 41)] {
        let dir = tmpdir(&format!("{cap}-{n}"));
        let mut a = Replay::new(layout(), cfg(cap)).unwrap();
        for g in 0..n / 2 {
            push(&mut a, g);
        }
        a.save(&dir).unwrap(); // save twice: incremental chunks
        let first = a.clone();
        for g in n / 2..n {
            push(&mut a, g);
        }
        a.save(&dir).unwrap();
        let b = Replay::load(&dir, layout(), cfg(cap)).unwrap();
        assert_eq!(a.total(), b.total());
        let sa = a.sample(5, 8, &mut ChaCha8Rng::seed_from_u64(3)).unwrap();
        let sb = b.sample(5, 8, &mut ChaCha8Rng::seed_from_u64(3)).unwrap();
        assert_eq!(sa, sb, "capacity {cap}, {n} steps");
        // until the newer position is committed and pruned, the older one still loads as it was
        let old = Replay::load_at(&dir, layout(), cfg(cap), Some(first.total())).unwrap();
        assert_eq!(old.total(), first.total());
        let (so, sf) = (
            old.sample(5, 8, &mut ChaCha8Rng::seed_from_u64(4)).unwrap(),
            first
                .sample(5, 8, &mut ChaCha8Rng::seed_from_u64(4))
                .unwrap(),
        );
        assert_eq!(so, sf, "capacity {cap}, the first save's position");
        a.prune(&dir).unwrap();
        let tails = files_named(&dir, "tail");
        assert_eq!(tails, 1, "one tail after pruning");
        // chunks that fell out of the ring are gone
        let chunks = files_named(&dir, "chunk-");
        assert!(
            chunks <= cap / 16 + 1,
            "{chunks} chunk files kept for capacity {cap}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

#[test]
fn a_truncated_chunk_is_a_clear_error() {
    let dir = tmpdir("trunc");
    let mut a = Replay::new(layout(), cfg(100)).unwrap();
    for g in 0..40 {
        push(&mut a, g);
    }
    a.save(&dir).unwrap();
    let chunk = dir.join("chunk-0000000001.safetensors");
    let bytes = std::fs::read(&chunk).unwrap();
    std::fs::write(&chunk, &bytes[..bytes.len() / 2]).unwrap();
    let err = Replay::load(&dir, layout(), cfg(100)).unwrap_err();
    assert!(matches!(err, Error::Corrupt { .. }), "{err}");
    assert!(err.to_string().contains("chunk-0000000001"), "{err}");
    // one flipped bit in a payload (the last column's last byte) fails its checksum
    let mut flipped = bytes.clone();
    let last = flipped.len() - 1;
    flipped[last] ^= 0x01;
    std::fs::write(&chunk, &flipped).unwrap();
    let err = Replay::load(&dir, layout(), cfg(100)).unwrap_err();
    assert!(
        err.to_string().contains("chunk-0000000001") && err.to_string().contains("checksum"),
        "{err}"
    );
    // a chunk of another format says so (the header's JSON, edited in place)
    let key = b"\\\"format\\\":1";
    let at = bytes
        .windows(key.len())
        .position(|w| w == key)
        .expect("the chunk names its format");
    let mut other = bytes.clone();
    other[at + key.len() - 1] = b'7';
    std::fs::write(&chunk, &other).unwrap();
    let err = Replay::load(&dir, layout(), cfg(100)).unwrap_err();
    assert!(err.to_string().contains("format 7"), "{err}");
    std::fs::write(&chunk, &bytes).unwrap();
    assert_eq!(Replay::load(&dir, layout(), cfg(100)).unwrap().total(), 40);
    // a mismatched layout is refused, too
    let other = StepLayout {
        state_dim: 5,
        ..layout()
    };
    assert!(matches!(
        Replay::load(&dir, other, cfg(100)),
        Err(Error::Corrupt { .. })
    ));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The MSAE's c_t at a training position equals its c_t on the episode's own stream from its
/// start (what the agent sees while acting): sampled sequences carry W − 1 rows of history, so
/// a sequence's first positions see their real past, cut only at true episode starts. Without
/// the history, positions near a sequence start see fewer states and their c_t differs.
#[test]
fn window_grounding_matches_the_episode_stream() {
    use candle_core::Device;
    use girl::batch::{ground, observations};
    use girl_grounding::MsaeConfig;

    let layout = StepLayout {
        state_dim: 3,
        pixels: None,
        action_dim: 1,
        feature_dim: 0,
    };
    let mut r = Replay::new(layout, cfg(1000)).unwrap();
    // episodes of several lengths, some shorter than the window; every state is unique
    let lengths = [23usize, 40, 9, 31, 18];
    let mut where_: std::collections::HashMap<u32, (usize, usize)> = Default::default();
    let (mut row, mut starts) = (0usize, Vec::new());
    for &len in &lengths {
        starts.push(row);
        for t in 0..len {
            let g = row as f32;
            let state = [(g * 0.37).sin(), (g * 0.11).cos(), g / 100.0];
            where_.insert(state[2].to_bits(), (starts.len() - 1, t));
            r.push(&StepRecord {
                state: Some(&state),
                pixels: None,
                action: &[0.1],
                reward: 0.0,
                is_first: t == 0,
                is_terminal: t + 1 == len,
                task: 0,
                features: None,
            })
            .unwrap();
            row += 1;
        }
    }
    let dev = Device::Cpu;
    let g = MsaeConfig {
        d_g: 8,
        ..MsaeConfig::small(3)
    }
    .build(&dev)
    .unwrap();
    let w = 16;
    let c_of = |b: &girl::replay::Batch| -> Vec<Vec<f32>> {
        let obs = observations(b, &layout, &dev).unwrap();
        let c = ground(&g, b, &obs, &layout, &dev).unwrap();
        let c = c.reshape((b.batch * b.seq, 8)).unwrap();
        c.to_vec2::<f32>().unwrap()
    };
    // the stream: each episode as one sequence from its start
    let stream: Vec<Vec<Vec<f32>>> = starts
        .iter()
        .zip(&lengths)
        .map(|(&s, &len)| c_of(&r.window(s, len).unwrap()))
        .collect();
    let worst = |history: usize| -> f32 {
        let b = r
            .sample_with_history(64, 12, history, &mut ChaCha8Rng::seed_from_u64(7))
            .unwrap();
        assert_eq!(b.history, history);
        let c = c_of(&b);
        let mut worst = 0f32;
        for (p, c) in c.iter().enumerate() {
            let (ep, t) = where_[&b.states[p * 3 + 2].to_bits()];
            for (a, s) in c.iter().zip(&stream[ep][t]) {
                worst = worst.max((a - s).abs());
            }
        }
        worst
    };
    let with = worst(w - 1);
    let without = worst(0);
    assert!(with < 1e-5, "with history: c_t differs by {with}");
    assert!(
        without > 1e-2,
        "without history the first positions differ ({without})"
    );
}

/// A refresh recomputes every stored row from its own observation, across the ring's wrap, in
/// runs of at most the chunk; a wrong length or a non-finite feature is an error that leaves
/// the generation as it was; a loaded replay is of generation 0 again.
#[test]
fn a_feature_refresh_recomputes_every_stored_row() {
    let mut r = Replay::new(layout(), cfg(50)).unwrap();
    for g in 0..137 {
        push(&mut r, g);
    }
    assert_eq!(r.feature_generation(), 0);
    // the new feature of a row: its state's first entry (= g) times 10, from the batch itself
    let mut runs = Vec::new();
    r.refresh_features(1, 16, |b| {
        runs.push(b.seq);
        assert_eq!(b.batch, 1);
        assert!(
            b.is_first[0] == 0.0 || b.states[0] as u64 % 7 == 0,
            "first row marked"
        );
        Ok(b.states.chunks(3).flat_map(|s| [s[0] * 10.0; 4]).collect())
    })
    .unwrap();
    assert_eq!(runs, [16, 16, 16, 2]);
    assert_eq!(r.feature_generation(), 1);
    let all = r.window(0, 50).unwrap();
    for (t, f) in all.features.chunks(4).enumerate() {
        assert_eq!(f, [(87 + t) as f32 * 10.0; 4], "row {}", 87 + t);
    }
    let before = r.clone();
    let short = r.refresh_features(2, 16, |b| Ok(vec![0.0; b.seq]));
    assert!(short.is_err());
    let nan = r.refresh_features(2, 16, |b| Ok(vec![f32::NAN; b.seq * 4]));
    assert!(nan.is_err());
    assert_eq!(r.feature_generation(), 1);
    assert_eq!(r.window(0, 16).unwrap(), before.window(0, 16).unwrap());
    assert!(r.refresh_features(2, 0, |_| Ok(Vec::new())).is_err());
    let dir = tmpdir("refresh");
    r.save(&dir).unwrap();
    let loaded = Replay::load(&dir, layout(), cfg(50)).unwrap();
    assert_eq!(loaded.feature_generation(), 0);
    let _ = std::fs::remove_dir_all(&dir);
}
