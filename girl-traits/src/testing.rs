//! Conformance checks that every implementation of a GIRL trait runs in its tests.
//!
//! Each check returns [`Error::Conformance`] naming the broken rule, so a failing test says
//! what the implementation got wrong:
//!
//! ```
//! use girl_traits::{testing, LineEnv};
//! testing::check_env(|| LineEnv::new(true), 3)?;
//! # Ok::<(), girl_traits::Error>(())
//! ```

use candle_core::{DType, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::{
    DriftStats, Env, Error, Grounder, Observation, ObservationSpace, Prior, Result, TrustRegion,
};
use crate::{Evaluator, ObsBatch};

fn fail(check: &'static str, message: impl Into<String>) -> Error {
    Error::Conformance {
        check,
        message: message.into(),
    }
}

fn ensure(cond: bool, check: &'static str, message: impl FnOnce() -> String) -> Result<()> {
    if cond {
        Ok(())
    } else {
        Err(fail(check, message()))
    }
}

fn check_obs(space: &ObservationSpace, obs: &Observation, when: &str) -> Result<()> {
    match (&space.state, &obs.state) {
        (Some(b), Some(s)) => {
            ensure(s.len() == b.dim(), "env.obs.state_shape", || {
                format!(
                    "{when}: state has {} entries, space says {}",
                    s.len(),
                    b.dim()
                )
            })?;
            ensure(s.iter().all(|v| v.is_finite()), "env.obs.finite", || {
                format!("{when}: non-finite state {s:?}")
            })?;
        }
        (None, None) => {}
        (Some(_), None) => {
            return Err(fail(
                "env.obs.state_present",
                format!("{when}: space has a state, observation none"),
            ))
        }
        (None, Some(_)) => {
            return Err(fail(
                "env.obs.state_present",
                format!("{when}: observation has a state the space does not declare"),
            ))
        }
    }
    match (&space.pixels, &obs.pixels) {
        (Some(p), Some(img)) => {
            ensure(
                img.space == *p && img.data.len() == p.len(),
                "env.obs.pixel_shape",
                || {
                    format!(
                        "{when}: frame {:?} with {} bytes, space says {p:?}",
                        img.space,
                        img.data.len()
                    )
                },
            )?;
        }
        (None, None) => {}
        _ => {
            return Err(fail(
                "env.obs.pixels_present",
                format!("{when}: pixels and space disagree"),
            ))
        }
    }
    Ok(())
}

/// Checks the [`Env`] contract on envs made by `make`, over `episodes` seeded episodes:
/// observations match the space; `reset` with a seed is reproducible (across instances);
/// stepping before reset and after the episode ends is [`Error::NeedsReset`]; wrong-length and
/// NaN actions are errors and out-of-bounds actions are accepted (clipped); rewards are finite;
/// a declared time limit truncates exactly at `max_episode_steps`.
pub fn check_env<E: Env>(mut make: impl FnMut() -> E, episodes: usize) -> Result<()> {
    let mut env = make();
    let id = env.id().to_string();
    let space = env.observation_space().clone();
    let act = env.action_space().clone();
    ensure(
        space.state.is_some() || space.pixels.is_some(),
        "env.space.nonempty",
        || format!("{id}: observes nothing"),
    )?;

    let zero = vec![0.0f32; act.dim()];
    ensure(
        matches!(env.step(&zero), Err(Error::NeedsReset { .. })),
        "env.step_before_reset",
        || format!("{id}: step before reset must be Error::NeedsReset"),
    )?;

    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for ep in 0..episodes {
        let seed = 1000 + ep as u64;
        let (o1, _) = env.reset(Some(seed))?;
        let (o2, _) = make().reset(Some(seed))?;
        ensure(o1 == o2, "env.reset_seeded", || {
            format!("{id}: two resets with seed {seed} differ")
        })?;
        check_obs(&space, &o1, "reset")?;

        if ep == 0 {
            let wrong = vec![0.0f32; act.dim() + 1];
            ensure(env.step(&wrong).is_err(), "env.action_shape", || {
                format!("{id}: accepted an action of length {}", act.dim() + 1)
            })?;
            let nan = vec![f32::NAN; act.dim()];
            ensure(env.step(&nan).is_err(), "env.action_nan", || {
                format!("{id}: accepted a NaN action")
            })?;
            let far: Vec<f32> = act
                .high()
                .iter()
                .map(|h| if h.is_finite() { h + 10.0 } else { 1e3 })
                .collect();
            let s = env.step(&far).map_err(|e| {
                fail(
                    "env.action_clip",
                    format!("{id}: out-of-bounds action must be clipped, got {e}"),
                )
            })?;
            check_obs(&space, &s.obs, "step")?;
            if s.done() {
                env.reset(Some(seed))?;
            }
        }

        let limit = env.max_episode_steps();
        let mut t = usize::from(ep == 0);
        loop {
            let a = act.sample(&mut rng);
            let s = env.step(&a)?;
            t += 1;
            check_obs(&space, &s.obs, "step")?;
            ensure(s.reward.is_finite(), "env.reward_finite", || {
                format!("{id}: reward {}", s.reward)
            })?;
            if let Some(l) = limit {
                ensure(t <= l, "env.time_limit", || {
                    format!("{id}: episode ran past its limit {l}")
                })?;
                if t == l && !s.terminated {
                    ensure(s.truncated, "env.time_limit", || {
                        format!("{id}: not truncated at step {l}")
                    })?;
                }
            }
            if s.done() {
                break;
            }
            ensure(t < 100_000, "env.terminates", || {
                format!("{id}: no episode end in 100000 steps")
            })?;
        }
        ensure(
            matches!(env.step(&zero), Err(Error::NeedsReset { .. })),
            "env.step_after_done",
            || format!("{id}: step after the episode ended must be Error::NeedsReset"),
        )?;
    }
    Ok(())
}

/// Checks a [`Grounder`] on a batch it should accept: output `[N, d_g]`, finite, deterministic
/// for the same input; that an empty batch is an error, not a panic; and, for a grounder with
/// cacheable features ([`Grounder::cache`]), that grounding from the cached features
/// alone gives the same `c_t` and that features of the wrong length are an error.
pub fn check_grounder(g: &dyn Grounder, batch: &ObsBatch) -> Result<()> {
    let n = batch.len()?;
    let c = g.ground(batch)?;
    ensure(c.dims() == [n, g.dim()], "grounder.shape", || {
        format!("output {:?}, expected [{n}, {}]", c.dims(), g.dim())
    })?;
    let v = c.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?;
    ensure(v.iter().all(|x| x.is_finite()), "grounder.finite", || {
        "non-finite grounding".into()
    })?;
    let again = g
        .ground(batch)?
        .to_dtype(DType::F64)?
        .flatten_all()?
        .to_vec1::<f64>()?;
    ensure(v == again, "grounder.deterministic", || {
        "two calls on the same batch differ".into()
    })?;
    ensure(
        g.ground(&ObsBatch::default()).is_err(),
        "grounder.empty_batch",
        || "accepted an empty batch".into(),
    )?;
    if let Some(cache) = g.cache() {
        let d = cache.feature_dim();
        let f = cache.features(batch)?;
        ensure(f.dims() == [n, d], "grounder.features_shape", || {
            format!("features {:?}, expected [{n}, {d}]", f.dims())
        })?;
        let cached = g
            .ground(&ObsBatch {
                features: Some(f.clone()),
                ..ObsBatch::default()
            })?
            .to_dtype(DType::F64)?
            .flatten_all()?
            .to_vec1::<f64>()?;
        let worst = v
            .iter()
            .zip(&cached)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        ensure(worst <= 1e-5, "grounder.cached_features", || {
            format!("grounding from cached features differs by {worst:e}")
        })?;
        let wrong = Tensor::zeros((n, d + 1), DType::F32, &f.device().clone())?;
        ensure(
            g.ground(&ObsBatch {
                features: Some(wrong),
                ..ObsBatch::default()
            })
            .is_err(),
            "grounder.features_dim",
            || format!("accepted cached features of length {} for d_f = {d}", d + 1),
        )?;
    }
    Ok(())
}

/// Checks a [`Prior`] at `h` `[N, d_h]`, `c` `[N, d_g]`: members `[K, N, d]` with finite means
/// and positive finite stds; mismatched batch sizes are an error.
pub fn check_prior(p: &dyn Prior, h: &Tensor, c: &Tensor) -> Result<()> {
    let n = h.dim(0)?;
    let m = p.members(h, c)?;
    let want = [p.ensemble_size(), n, p.latent_dim()];
    ensure(m.mean().dims() == want, "prior.shape", || {
        format!("members {:?}, expected {want:?}", m.mean().dims())
    })?;
    let std = m
        .std()
        .to_dtype(DType::F64)?
        .flatten_all()?
        .to_vec1::<f64>()?;
    ensure(
        std.iter().all(|s| s.is_finite() && *s > 0.0),
        "prior.std_positive",
        || "non-positive or non-finite std".into(),
    )?;
    let mean = m
        .mean()
        .to_dtype(DType::F64)?
        .flatten_all()?
        .to_vec1::<f64>()?;
    ensure(
        mean.iter().all(|s| s.is_finite()),
        "prior.mean_finite",
        || "non-finite mean".into(),
    )?;
    if n > 1 {
        let short = c.narrow(0, 0, n - 1)?;
        ensure(
            p.members(h, &short).is_err(),
            "prior.batch_mismatch",
            || "accepted h and c with different N".into(),
        )?;
    }
    Ok(())
}

/// Checks a [`TrustRegion`] over `tasks` tasks: β is finite and positive after a stream of
/// random statistics; NaN/inf statistics are rejected and leave β and δ unchanged.
pub fn check_trust_region(tr: &mut dyn TrustRegion, tasks: usize) -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for step in 0..200u64 {
        let task = (step as usize) % tasks.max(1);
        let stats = DriftStats {
            drift: rand::Rng::random_range(&mut rng, 0.0..5.0),
            eig: rand::Rng::random_range(&mut rng, 0.0..2.0),
            rpl: rand::Rng::random_range(&mut rng, 0.0..2.0),
            env_step: step * 100,
        };
        tr.update(task, &stats)?;
        let b = tr.beta(task)?;
        ensure(b.is_finite() && b > 0.0, "trust.beta_positive", || {
            format!("β = {b} after step {step}")
        })?;
    }
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let before = (tr.beta(0)?, tr.delta(0)?);
        for stats in [
            DriftStats {
                drift: bad,
                eig: 0.1,
                rpl: 0.1,
                env_step: 0,
            },
            DriftStats {
                drift: 0.1,
                eig: bad,
                rpl: 0.1,
                env_step: 0,
            },
            DriftStats {
                drift: 0.1,
                eig: 0.1,
                rpl: bad,
                env_step: 0,
            },
        ] {
            ensure(
                tr.update(0, &stats).is_err(),
                "trust.rejects_non_finite",
                || format!("accepted {stats:?}"),
            )?;
        }
        let after = (tr.beta(0)?, tr.delta(0)?);
        ensure(before == after, "trust.state_kept_on_error", || {
            format!("{before:?} became {after:?}")
        })?;
    }
    Ok(())
}

/// Checks an [`Evaluator`]: metrics on `input` are finite, and evaluating twice gives the same.
pub fn check_evaluator<V: Evaluator>(e: &V, input: &V::Input) -> Result<()> {
    let m = e.evaluate(input)?;
    ensure(!m.is_empty(), "evaluator.nonempty", || "no metrics".into())?;
    ensure(
        m.values().all(|v| v.is_finite()),
        "evaluator.finite",
        || format!("{m:?}"),
    )?;
    ensure(m == e.evaluate(input)?, "evaluator.deterministic", || {
        "two evaluations differ".into()
    })?;
    Ok(())
}
