#!/usr/bin/env python3
"""Golden values for girl-eval from rliable (PyPI), and the rliable side of the bench.

Pinned versions (requirements.txt beside this file): rliable 1.2.0, numpy 2.4.6,
scipy 1.17.1, arch 7.2.0, pandas 2.3.3 (arch 7.2 does not import with
pandas 3), Python 3.11.

    python girl-eval/scripts/rliable_fixtures.py fixtures [--out girl-eval/tests/fixtures]
    python girl-eval/scripts/rliable_fixtures.py bench --input SCORES.json --reps 50000

`fixtures` writes one JSON file per generated score set (small, large, ties, unequal runs)
with rliable's point estimates, percentile and BCa intervals (with the bootstrap size, the
share of replicates below the estimate and the BCa acceleration, so the Rust tests can judge
interval ends by their Monte Carlo error), probability of improvement, performance profiles,
scipy's trimmed means, and scipy's Wilcoxon signed-rank tests.

`bench` times rliable's stratified-bootstrap IQM intervals (`get_interval_estimates` with
`metrics.aggregate_iqm`) on a SCORES.json file and prints {"seconds": ..., "reps": ...}.
"""

import argparse
import json
import os
import sys
import time

import numpy as np
import scipy
import scipy.stats
import arch
import arch.bootstrap.base as arch_base
import rliable
from rliable import library as rly
from rliable import metrics

AGGREGATES = {
    "iqm": metrics.aggregate_iqm,
    "median": metrics.aggregate_median,
    "mean": metrics.aggregate_mean,
    "optimality_gap": metrics.aggregate_optimality_gap,
}


def versions():
    return {
        "python": sys.version.split()[0],
        "rliable": getattr(rliable, "__version__", "1.2.0"),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "arch": arch.__version__,
    }


def as_method(scores, tasks):
    """runs x tasks matrix -> {"TASK": [runs]} (SCORES.json layout)."""
    return {t: [float(v) for v in scores[:, j]] for j, t in enumerate(tasks)}


def interval(bs_cls, data, func, method, reps, size, seed, kw=None):
    """What rliable.library.get_interval_estimates does, keeping the bootstrap object."""
    np.random.seed(seed)  # rliable's update_indices draws from the global numpy RNG
    bs = bs_cls(*data, **(kw or {}))
    ci = bs.conf_int(func, reps=reps, size=size, method=method)
    results = np.asarray(bs._results).ravel()
    base = float(np.asarray(bs._base).ravel()[0])
    out = {
        "lo": float(ci[0].ravel()[0]),
        "hi": float(ci[1].ravel()[0]),
        "reps": reps,
        "p_below": float(np.mean(results < base)),
    }
    if method == "bca":
        jk = arch_base._loo_jackknife(func, bs._num_items, bs._args, bs._kwargs, None)
        out["acceleration"] = float(np.asarray(arch_base._get_acceleration(jk)).ravel()[0])
    return out


def scalar(f):
    return lambda *a: np.array([f(*a)])


def case(name, x, y, tasks, agg_reps, pi_reps, seed, profile=False):
    doc = {"name": name, "versions": versions(), "confidence": 0.95,
           "methods": {"x": as_method(x, tasks), "y": as_method(y, tasks)},
           "aggregates": {}, "pi": {}}
    for mname, scores in (("x", x), ("y", y)):
        entry = {}
        for key, f in AGGREGATES.items():
            e = {"point": float(f(scores))}
            for method in ("percentile", "bca"):
                try:
                    e[method] = interval(rly.StratifiedBootstrap, (scores,), scalar(f), method,
                                         agg_reps, 0.95, seed)
                except (RuntimeError, ValueError) as err:
                    e[method] = {"error": str(err)}
            entry[key] = e
        doc["aggregates"][mname] = entry
    pi = {"point": float(metrics.probability_of_improvement(x, y)),
          "point_yx": float(metrics.probability_of_improvement(y, x))}
    for method in ("percentile", "bca"):
        try:
            pi[method] = interval(rly.StratifiedIndependentBootstrap, (x, y),
                                  metrics.probability_of_improvement, method, pi_reps, 0.95, seed + 1)
        except (RuntimeError, ValueError) as err:
            pi[method] = {"error": str(err)}
    doc["pi"] = pi
    if profile:
        taus = np.linspace(-0.25, 1.25, 13)
        doc["profile"] = {"taus": taus.tolist(), "reps": 2000}
        for kind, use_runs in (("runs", True), ("task_means", False)):
            np.random.seed(seed + 2)
            prof, cis = rly.create_performance_profile({"x": x}, taus, use_score_distribution=use_runs,
                                                       reps=2000)
            doc["profile"][kind] = {"values": prof["x"].tolist(), "lo": cis["x"][0].tolist(),
                                    "hi": cis["x"][1].tolist()}
    return doc


def scores(rng, runs, tasks, ties=False):
    means = rng.uniform(0.1, 1.2, size=tasks)
    s = rng.normal(means, 0.25, size=(runs, tasks))
    if ties:
        s = np.round(s, 1)
    return s


def wilcoxon_cases(rng):
    cases = []
    def add(name, x, y):
        r = scipy.stats.wilcoxon(x, y)
        cases.append({"name": name, "x": [float(v) for v in x], "y": [float(v) for v in y],
                      "statistic": float(r.statistic), "p_value": float(r.pvalue)})
    add("r_example_exact", [1.83, 0.50, 1.62, 2.48, 1.68, 1.88, 1.55, 3.06, 1.30],
        [0.878, 0.647, 0.598, 2.05, 1.06, 1.29, 1.06, 3.14, 1.29])
    x = rng.normal(0.6, 0.2, 10); y = rng.normal(0.5, 0.2, 10)
    add("n10_exact", x, y)
    add("n10_ties_permutation", np.round(x, 1), np.round(y, 1))
    xz = x.copy(); xz[[2, 5]] = y[[2, 5]]
    add("n10_zeros_permutation", xz, y)
    x = rng.normal(0.6, 0.2, 30); y = rng.normal(0.5, 0.2, 30)
    add("n30_exact", x, y)
    add("n30_ties_asymptotic", np.round(x, 1), np.round(y, 1))
    xz = x.copy(); xz[[0, 7, 9]] = y[[0, 7, 9]]
    add("n30_zeros_asymptotic", xz, y)
    x = rng.normal(0.6, 0.2, 60); y = rng.normal(0.55, 0.2, 60)
    add("n60_asymptotic", x, y)
    add("all_greater_n8", np.arange(8) + 10.0, np.arange(8) * 0.5)
    return cases


def fixtures(out):
    os.makedirs(out, exist_ok=True)
    rng = np.random.default_rng(20240607)
    written = []
    def dump(name, doc):
        path = os.path.join(out, f"{name}.json")
        with open(path, "w") as f:
            json.dump(doc, f, indent=1, allow_nan=False)
            f.write("\n")
        written.append(path)

    t4 = [f"task{j}" for j in range(4)]
    dump("small", case("small", scores(rng, 3, 4), scores(rng, 3, 4), t4, 50000, 10000, 11, profile=True))
    t18 = [f"task{j:02d}" for j in range(18)]
    dump("large", case("large", scores(rng, 10, 18), scores(rng, 10, 18), t18, 50000, 2000, 12, profile=True))
    t6 = [f"task{j}" for j in range(6)]
    x = scores(rng, 5, 6, ties=True); y = scores(rng, 5, 6, ties=True)
    y[:, 0] = x[:, 0]              # identical runs on one task: PI 0.5 by rliable's special case
    x[:, 1] = 0.5; y[:, 1] = 0.5   # all tied
    dump("ties", case("ties", x, y, t6, 50000, 5000, 13))
    t5 = [f"task{j}" for j in range(5)]
    dump("unequal_runs", case("unequal_runs", scores(rng, 5, 5), scores(rng, 8, 5), t5, 50000, 5000, 14))

    trims = []
    for n in range(1, 14):
        v = rng.normal(size=n)
        trims.append({"values": v.tolist(), "trim_mean_25": float(scipy.stats.trim_mean(v, 0.25))})
    dump("scipy_stats", {"versions": versions(), "trim_mean": trims, "wilcoxon": wilcoxon_cases(rng)})
    for p in written:
        print(p)


def bench(input_path, reps):
    with open(input_path) as f:
        raw = json.load(f)
    score_dict = {}
    for name, tasks in raw.items():
        keys = sorted(tasks)
        score_dict[name] = np.array([tasks[k] for k in keys], dtype=float).T  # runs x tasks
    np.random.seed(0)
    start = time.perf_counter()
    points, cis = rly.get_interval_estimates(score_dict, lambda x: np.array([metrics.aggregate_iqm(x)]),
                                             reps=reps)
    seconds = time.perf_counter() - start
    print(json.dumps({"seconds": seconds, "reps": reps, "methods": len(score_dict),
                      "iqm": {k: [float(points[k][0]), float(cis[k][0][0]), float(cis[k][1][0])]
                              for k in points},
                      "versions": versions()}))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("fixtures")
    f.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "tests", "fixtures"))
    b = sub.add_parser("bench")
    b.add_argument("--input", required=True)
    b.add_argument("--reps", type=int, default=50000)
    a = p.parse_args()
    if a.cmd == "fixtures":
        fixtures(a.out)
    else:
        bench(a.input, a.reps)


if __name__ == "__main__":
    main()
