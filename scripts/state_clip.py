#!/usr/bin/env python3
"""How much of a run's state input the state normaliser saturates.

    .venv/bin/python scripts/state_clip.py RUN_DIR [--traces TRACES.jsonl] [--last N] [--json OUT]

The normaliser (src/normalise.rs) maps a state to clip((x − mean) / std, ±10) with the mean and
std of the prefill, refitting only the dimensions it lists. A dimension that the policy drives
further than random actions did is clipped from then on, and the world model, which reads only
normalised states, cannot tell the values past the clip apart. This reads the newest
checkpoint's normaliser (`state.json`, `agent.state_norm`) and the run's replay chunks (the
training episodes it still holds; scripts/replay_chunks.py, numpy), and prints per dimension the
range the clip keeps, in physical units, and the share of stored states past it, over the
replay and over its last N rows (default 10⁴); with `--traces` (`girl eval --record`) also
over those evaluation episodes. Needs numpy.
"""
import argparse
import glob
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from replay_chunks import files, read  # noqa: E402

CLIP = 10.0


def state_norm(run):
    ckpts = sorted(glob.glob(f"{run}/checkpoints/ckpt-*/state.json"))
    if not ckpts:
        raise SystemExit(f"{run}: no checkpoint with a state.json")
    state = json.load(open(ckpts[-1]))
    norm = state.get("agent", {}).get("state_norm")
    if norm is None:
        raise SystemExit(f"{ckpts[-1]}: no agent.state_norm (a pixel-only run, or no prefill yet)")
    return os.path.basename(os.path.dirname(ckpts[-1])), norm


def replay_states(run):
    paths = files(run)
    if not paths:
        raise SystemExit(f"{run}: no replay chunks under replay/task-0")
    return np.concatenate([read(p)[1]["states"] for p in paths])


def shares(states, mean, std):
    z = (states - mean) / std
    past = np.abs(z) > CLIP
    return past.mean(0), past.any(1).mean(), np.percentile(np.abs(z), 99, axis=0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run")
    ap.add_argument("--traces", help="a `girl eval --record` file of the same run")
    ap.add_argument("--last", type=int, default=10_000, help="the replay's newest rows (10⁴)")
    ap.add_argument("--json", help="also write the table here")
    a = ap.parse_args()
    ckpt, norm = state_norm(a.run)
    mean, std = np.array(norm["mean"]), np.array(norm["std"])
    states = replay_states(a.run)
    cols = {"replay": shares(states, mean, std), f"last {a.last}": shares(states[-a.last:], mean, std)}
    if a.traces:
        tr = [json.loads(line) for line in open(a.traces)]
        cols["evaluation"] = shares(np.concatenate([np.array(t["states"]) for t in tr]), mean, std)
    refit = norm.get("refit", [])
    print(f"{a.run} at {ckpt}: {len(states)} replay rows; refitted dimensions {refit}")
    head = " | ".join(f"past the clip, {k}" for k in cols)
    print(f"| dim | mean | std | range kept | {head} | p99 of |z|, {list(cols)[-1]} |")
    print("|---:|---:|---:|---|" + "---:|" * (len(cols) + 1))
    table = []
    for i in range(len(mean)):
        lo, hi = mean[i] - CLIP * std[i], mean[i] + CLIP * std[i]
        row = {"dim": i, "mean": float(mean[i]), "std": float(std[i]), "kept": [float(lo), float(hi)]}
        cells = []
        for k, (per, _, _) in cols.items():
            row[k] = float(per[i])
            cells.append(f"{100 * per[i]:.1f}%")
        p99 = list(cols.values())[-1][2][i]
        row["p99_abs_z"] = float(p99)
        table.append(row)
        print(f"| {i} | {mean[i]:.3f} | {std[i]:.3f} | [{lo:.2f}, {hi:.2f}] | " + " | ".join(cells) + f" | {p99:.1f} |")
    anys = " | ".join(f"{100 * v[1]:.1f}%" for v in cols.values())
    print(f"| any | | | | {anys} | |")
    if a.json:
        out = {"run": a.run, "checkpoint": ckpt, "refit": refit, "clip": CLIP, "dims": table,
               "any": {k: float(v[1]) for k, v in cols.items()}}
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
