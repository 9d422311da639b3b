//! girl-eval against rliable 1.2.0 (fixtures made by `scripts/rliable_fixtures.py`).
//!
//! Point estimates must agree to 1e-9. Interval ends come from two independent Monte Carlo
//! bootstraps (rliable's with B_rl resamples, ours with B resamples), so they cannot agree
//! exactly; the test asks whether rliable's end sits where it should in *our* bootstrap
//! distribution. An end at nominal level p (0.025, 0.975, or the BCa-adjusted levels computed
//! from rliable's recorded bias share and acceleration) passes if the share of our replicates
//! below it is within K = 4 standard errors of p, where the standard error of an empirical
//! quantile level is sqrt(p (1 − p) (1/B + 1/B_rl)). That is the Monte Carlo error in
//! probability units, which works for discrete bootstrap distributions (PI, medians of few
//! tasks, tied scores) where an error in score units is meaningless. The BCa acceleration is
//! deterministic (a jackknife) and must match to 1e-9; the bias share p̂₀ must match within
//! K standard errors.
//!
//! Our side uses B = 6 000 resamples (2 000 for the profiles) instead of 50 000: the point here is
//! correctness, the tolerance accounts for B, and the tests stay fast in debug builds.

use girl_eval::bootstrap::{bca_acceleration, bca_levels, percentile_sorted};
use girl_eval::metrics::probability_of_improvement;
use girl_eval::normal;
use girl_eval::profile::{performance_profile, ProfileKind};
use girl_eval::{Aggregate, Bootstrap, IntervalMethod, ScoreMatrix, ScoreSet};
use serde_json::Value;

const K: f64 = 4.0;
const B_AGG: usize = 6_000;
const B_PI: usize = 6_000;

fn fixture(name: &str) -> Value {
    let path = format!("{}/tests/fixtures/{name}.json", env!("CARGO_MANIFEST_DIR"));
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn aggregate(key: &str) -> Aggregate {
    match key {
        "iqm" => Aggregate::Iqm,
        "median" => Aggregate::Median,
        "mean" => Aggregate::Mean,
        "optimality_gap" => Aggregate::OptimalityGap { gamma: 1.0 },
        _ => panic!("unknown aggregate {key}"),
    }
}

fn close(a: f64, b: f64, tol: f64, what: &str) {
    assert!(
        (a - b).abs() <= tol,
        "{what}: {a} vs {b} (|Δ| = {:e})",
        (a - b).abs()
    );
}

/// rliable's interval end `end` at level `p` against our sorted replicates.
fn check_end(ours: &[f64], b_rl: usize, end: f64, p: f64, what: &str) {
    let b = ours.len() as f64;
    let eps = 1e-12 * end.abs().max(1.0);
    let below = ours.iter().filter(|&&v| v < end - eps).count() as f64 / b;
    let at_most = ours.iter().filter(|&&v| v <= end + eps).count() as f64 / b;
    let se = (p * (1.0 - p) * (1.0 / b + 1.0 / b_rl as f64)).sqrt();
    assert!(
        at_most >= p - K * se && below <= p + K * se,
        "{what}: rliable's end {end} sits at level [{below}, {at_most}] of our bootstrap, \
         nominal {p} ± {} (our interval would be {})",
        K * se,
        percentile_sorted(ours, p)
    );
}

fn check_interval(
    ours_sorted: &[f64],
    base: f64,
    jk: &[f64],
    rl: &Value,
    confidence: f64,
    what: &str,
) {
    let b_rl = rl["reps"].as_u64().unwrap() as usize;
    let alpha = (1.0 - confidence) / 2.0;
    let (lo, hi) = (rl["lo"].as_f64().unwrap(), rl["hi"].as_f64().unwrap());
    let (p_lo, p_hi) = if let Some(a_rl) = rl.get("acceleration") {
        let a_rl = a_rl.as_f64().unwrap();
        let a = bca_acceleration(jk).unwrap();
        close(a, a_rl, 1e-9, &format!("{what}: BCa acceleration"));
        let p0_rl = rl["p_below"].as_f64().unwrap();
        // Replicates that equal the estimate up to rounding may fall on either side in
        // either implementation (see `bca_bias`), so p0 is judged against the range of
        // shares that rounding allows.
        let n = ours_sorted.len() as f64;
        let eps = 1e-12 * base.abs().max(1.0);
        let p0_below = ours_sorted.iter().filter(|&&v| v < base - eps).count() as f64 / n;
        let p0_at_most = ours_sorted.iter().filter(|&&v| v <= base + eps).count() as f64 / n;
        let se = (p0_rl * (1.0 - p0_rl) * (1.0 / n + 1.0 / b_rl as f64)).sqrt();
        assert!(
            p0_rl >= p0_below - K * se && p0_rl <= p0_at_most + K * se,
            "{what}: BCa bias share: rliable {p0_rl}, ours in [{p0_below}, {p0_at_most}] ± {}",
            K * se
        );
        bca_levels(normal::ppf(p0_rl), a_rl, confidence)
    } else {
        (alpha, 1.0 - alpha)
    };
    check_end(ours_sorted, b_rl, lo, p_lo, &format!("{what}: lo"));
    check_end(ours_sorted, b_rl, hi, p_hi, &format!("{what}: hi"));
}

fn sorted(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_unstable_by(f64::total_cmp);
    v
}

fn run_case(name: &str) {
    let doc = fixture(name);
    let set = ScoreSet::from_json_str(&doc["methods"].to_string()).unwrap();
    let confidence = doc["confidence"].as_f64().unwrap();
    let keys = ["iqm", "median", "mean", "optimality_gap"];
    let aggs: Vec<Aggregate> = keys.iter().map(|k| aggregate(k)).collect();
    for (method, m) in set.iter() {
        let bs = Bootstrap {
            reps: B_AGG,
            confidence,
            seed: 5,
            ..Bootstrap::default()
        };
        let reps = bs
            .replicates(m, 1, aggs.len(), |r, _, out| {
                for (o, a) in out.iter_mut().zip(&aggs) {
                    *o = a.compute(r);
                }
            })
            .unwrap();
        let ours_pct = bs.aggregates(m, &aggs, 1).unwrap();
        let ours_bca = Bootstrap {
            method: IntervalMethod::Bca,
            ..bs.clone()
        }
        .aggregates(m, &aggs, 1)
        .unwrap();
        for (j, key) in keys.iter().enumerate() {
            let what = format!("{name}/{method}/{key}");
            let rl = &doc["aggregates"][method][key];
            let point = aggs[j].compute(m);
            close(
                point,
                rl["point"].as_f64().unwrap(),
                1e-9,
                &format!("{what}: point"),
            );
            let col = sorted(reps.column(j));
            // Our percentile interval is exactly the percentiles of these replicates.
            close(
                ours_pct[j].lo,
                percentile_sorted(&col, (1.0 - confidence) / 2.0),
                0.0,
                &what,
            );
            let jk: Vec<f64> = (0..m.num_runs())
                .map(|r| aggs[j].compute(&m.without_run(r)))
                .collect();
            for method_name in ["percentile", "bca"] {
                let rl_ci = &rl[method_name];
                assert!(
                    rl_ci.get("error").is_none(),
                    "{what}: rliable failed: {rl_ci}"
                );
                check_interval(
                    &col,
                    point,
                    &jk,
                    rl_ci,
                    confidence,
                    &format!("{what}/{method_name}"),
                );
            }
            let bca = ours_bca[j];
            assert!(
                bca.lo <= bca.point && bca.point <= bca.hi,
                "{what}: our BCa interval {bca:?}"
            );
        }
    }

    let (x, y) = (set.get("x").unwrap(), set.get("y").unwrap());
    let pi = &doc["pi"];
    let point = probability_of_improvement(x, y).unwrap();
    close(
        point,
        pi["point"].as_f64().unwrap(),
        1e-9,
        &format!("{name}: PI point"),
    );
    close(
        probability_of_improvement(y, x).unwrap(),
        pi["point_yx"].as_f64().unwrap(),
        1e-9,
        &format!("{name}: PI(y, x)"),
    );
    let bs = Bootstrap {
        reps: B_PI,
        confidence,
        seed: 9,
        ..Bootstrap::default()
    };
    let reps = sorted(bs.pi_replicates(x, y).unwrap());
    let equal_runs = x.num_runs() == y.num_runs();
    let jk: Vec<f64> = if equal_runs {
        (0..x.num_runs())
            .map(|r| probability_of_improvement(&x.without_run(r), &y.without_run(r)).unwrap())
            .collect()
    } else {
        vec![]
    };
    check_interval(
        &reps,
        point,
        &jk,
        &pi["percentile"],
        confidence,
        &format!("{name}: PI percentile"),
    );
    let ours_bca = Bootstrap {
        method: IntervalMethod::Bca,
        ..bs.clone()
    }
    .probability_of_improvement(x, y);
    if let Some(err) = pi["bca"].get("error") {
        assert!(
            ours_bca.is_err(),
            "{name}: rliable's BCa failed ({err}) but ours gave {ours_bca:?}"
        );
    } else {
        check_interval(
            &reps,
            point,
            &jk,
            &pi["bca"],
            confidence,
            &format!("{name}: PI bca"),
        );
        ours_bca.unwrap();
    }

    if let Some(prof) = doc.get("profile") {
        let taus: Vec<f64> = prof["taus"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let b_rl = prof["reps"].as_u64().unwrap() as usize;
        for (kind, key) in [
            (ProfileKind::Runs, "runs"),
            (ProfileKind::TaskMeans, "task_means"),
        ] {
            let bs = Bootstrap {
                reps: 2_000,
                confidence,
                seed: 3,
                ..Bootstrap::default()
            };
            let p = performance_profile(x, &taus, kind, &bs, 0).unwrap();
            let rl = &prof[key];
            for (i, tau) in taus.iter().enumerate() {
                let what = format!("{name}: profile {key} at τ = {tau}");
                close(p.values[i], rl["values"][i].as_f64().unwrap(), 1e-9, &what);
            }
            // Bands: rliable's ends at levels 0.025 / 0.975 of our replicates at each τ.
            let reps = bs
                .replicates(x, 0, taus.len(), |m, _, out| {
                    let vals: Vec<f64> = match kind {
                        ProfileKind::Runs => m.values().to_vec(),
                        ProfileKind::TaskMeans => m.task_means(),
                    };
                    for (o, t) in out.iter_mut().zip(&taus) {
                        *o = vals.iter().filter(|&&v| v > *t).count() as f64 / vals.len() as f64;
                    }
                })
                .unwrap();
            for (i, tau) in taus.iter().enumerate() {
                let col = sorted(reps.column(i));
                close(
                    p.lo[i],
                    percentile_sorted(&col, 0.025),
                    0.0,
                    "profile band is the replicates' percentile",
                );
                let what = format!("{name}: profile {key} band at τ = {tau}");
                check_end(&col, b_rl, rl["lo"][i].as_f64().unwrap(), 0.025, &what);
                check_end(&col, b_rl, rl["hi"][i].as_f64().unwrap(), 0.975, &what);
            }
        }
    }
}

#[test]
fn small_matches_rliable() {
    run_case("small");
}

#[test]
fn large_matches_rliable() {
    run_case("large");
}

#[test]
fn ties_match_rliable() {
    run_case("ties");
}

#[test]
fn unequal_runs_match_rliable() {
    run_case("unequal_runs");
}

#[test]
fn trim_mean_and_wilcoxon_match_scipy() {
    let doc = fixture("scipy_stats");
    for c in doc["trim_mean"].as_array().unwrap() {
        let v: Vec<f64> = c["values"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        close(
            girl_eval::metrics::trim_mean(&v, 0.25),
            c["trim_mean_25"].as_f64().unwrap(),
            1e-12,
            &format!("trim_mean n={}", v.len()),
        );
        let m = ScoreMatrix::new([("t", v.clone())]).unwrap();
        close(
            Aggregate::Iqm.compute(&m),
            c["trim_mean_25"].as_f64().unwrap(),
            1e-12,
            "IQM of one task",
        );
    }
    for c in doc["wilcoxon"].as_array().unwrap() {
        let name = c["name"].as_str().unwrap();
        let f = |k: &str| -> Vec<f64> {
            c[k].as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        };
        let r = girl_eval::wilcoxon::wilcoxon_signed_rank(&f("x"), &f("y")).unwrap();
        close(
            r.statistic,
            c["statistic"].as_f64().unwrap(),
            1e-9,
            &format!("{name}: statistic"),
        );
        close(
            r.p_value,
            c["p_value"].as_f64().unwrap(),
            1e-9,
            &format!("{name}: p ({:?})", r.method),
        );
    }
}
