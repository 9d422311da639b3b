#!/usr/bin/env python3
"""Which state dimensions the normaliser's refit lists on a run's replay (docs/agent.md,
"State normalisation"): replays the rule episode by episode over the run's stored episode starts
against the std its checkpoint holds, the rule `std over the starts > fitted std`.

    .venv/bin/python scripts/state_norm_refit.py RUN_DIR [RUN_DIR ...]

Prints per run the episode starts read, the largest ratio start-spread / fitted std seen at any
episode end, and the dimensions that ratio put above 1. It needs only numpy (the safetensors
chunks are read by hand, scripts/replay_chunks.py). Run it on a run written before the refit to see what the refit would
have changed; on a run written after, the checkpoint's std already holds the refit's values.
"""
import json
import sys

import numpy as np

from replay_chunks import files, read


def check(run):
    states, first = [], []
    for f in files(run):
        _, d = read(f)
        flags = d["first"].reshape(-1)
        states.append(d["states"].reshape(len(flags), -1))
        first.append(flags)
    states = np.concatenate(states).astype(np.float64)
    first = np.concatenate(first)
    latest = open(f"{run}/checkpoints/LATEST").read().strip()
    norm = json.load(open(f"{run}/checkpoints/{latest}/state.json"))["agent"]["state_norm"]
    std = np.array(norm["std"], dtype=np.float32)
    starts = np.where(first > 0)[0]
    worst, listed = 0.0, set()
    for k in range(1, len(starts) + 1):
        spread = states[starts[:k]].std(0).astype(np.float32)
        worst = max(worst, float((spread / std).max()))
        listed |= set(np.where(spread > std)[0].tolist())
    return {"starts": len(starts), "max_ratio": round(worst, 3), "listed": sorted(listed)}


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    for run in sys.argv[1:]:
        print(run, json.dumps(check(run)))
