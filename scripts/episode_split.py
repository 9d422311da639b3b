#!/usr/bin/env python3
"""How each run's final policy splits its held-out episodes, from the runs' `final-eval.json`.

    python3 scripts/episode_split.py [--above 300] [--json OUT.json] RUN_DIR|final-eval.json ...

On a task whose episode either succeeds or scores next to nothing (DMC finger-turn_hard: a
reward of 1 on every step the spinner's tip is in the target, so an episode returns about 900
once it is turned early and 0 when it is not), a run's mean return is its success rate times
what a success returns, and an evaluation of n episodes has the binomial spread of that rate.
Per run it prints the mean return, the share of episodes above `--above` (a success), the
mean return of those, and the standard error of a 10-episode evaluation's mean at that rate
(the suite's protocol: 10 episodes every 10⁴ env steps). Directories are searched for
`final-eval.json` (`girl eval` and the suite's `--final-evals` write it). Plain Python.
"""
import argparse
import json
import math
import os
import sys


def finals(paths):
    for p in paths:
        if os.path.isdir(p):
            for root, _, names in sorted(os.walk(p)):
                if "final-eval.json" in names:
                    yield os.path.join(root, "final-eval.json")
        else:
            yield p


def split(path, above):
    with open(path) as f:
        d = json.load(f)
    eps = [v for k, v in d.items() if k.startswith("return_task0_ep")]
    if not eps:
        raise SystemExit(f"{path}: no per-episode returns (return_task0_epN)")
    wins = [e for e in eps if e > above]
    rate = len(wins) / len(eps)
    win_mean = sum(wins) / len(wins) if wins else 0.0
    # a 10-episode mean at this rate, each success returning win_mean: binomial spread
    se10 = win_mean * math.sqrt(rate * (1 - rate) / 10)
    return {
        "file": path,
        "method": d.get("method"),
        "env_steps": d.get("env_steps"),
        "episodes": len(eps),
        "mean": sum(eps) / len(eps),
        "success_rate": rate,
        "success_mean": win_mean,
        "se_of_10_episode_mean": se10,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("paths", nargs="+")
    ap.add_argument("--above", type=float, default=300.0, help="a success returns more than this")
    ap.add_argument("--json", help="write the rows here")
    a = ap.parse_args()
    rows = [split(p, a.above) for p in finals(a.paths)]
    if not rows:
        sys.exit("no final-eval.json under the paths given")
    print("| run | episodes | mean | success (> %g) | mean of a success | s.e. of a 10-episode mean |" % a.above)
    print("|---|---:|---:|---:|---:|---:|")
    for r in rows:
        run = os.path.dirname(r["file"]) or r["file"]
        print(
            f"| {run} | {r['episodes']} | {r['mean']:.1f} | {100 * r['success_rate']:.0f}% "
            f"| {r['success_mean']:.1f} | {r['se_of_10_episode_mean']:.1f} |"
        )
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
