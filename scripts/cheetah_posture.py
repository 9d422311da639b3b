#!/usr/bin/env python3
"""What a cheetah-run policy does on each evaluation episode, from `girl eval --record FILE`.

    python3 scripts/cheetah_posture.py TRACES.jsonl [--json OUT.json]
    .venv/bin/python scripts/cheetah_posture.py --replay RUN_DIR   # training episodes (numpy)

DMC cheetah-run's state is `position` (rootz, rooty, bthigh, bshin, bfoot, fthigh, fshin,
ffoot; rootx is left out) then `velocity` (rootx, rootz, rooty, then the six joints), so
state[1] is the torso's pitch `rooty` (radians, 0 upright, a hinge that can wind past ±π) and
state[8] the forward speed (the reward is min(speed / 10, 1)). Per episode it prints the
return, the mean speed, the share of steps with the torso past a quarter turn (|pitch| > π/2,
on its back or its nose), the step it first got there, and the pitch at the end. With
`--replay` it reads the run's replay chunks instead (the training episodes the replay still
holds, played with the actor's samples) and counts, per 10⁴ env steps, the episodes that turned
past a quarter turn and their mean return (with numpy: scripts/replay_chunks.py reads the
chunks). The traces need plain Python only.
"""
import argparse
import json
import math
import sys
from collections import defaultdict


def replay_episodes(run_dir):
    """Every whole training episode in the run's replay: (env step at its start, return,
    whether the torso turned past a quarter turn)."""
    from replay_chunks import files, read  # numpy: only this mode needs it

    paths = files(run_dir)
    if not paths:
        raise SystemExit(f"{run_dir}: no replay chunks under replay/task-0")
    start, states, rewards, first = None, [], [], []
    for p in paths:
        meta, d = read(p)
        if d["states"].shape[1] != 17:
            raise SystemExit(f"{p}: states of width {d['states'].shape[1]}, not cheetah-run's 17")
        start = meta["first_row"] if start is None else start
        states += d["states"].tolist()
        rewards += d["rewards"].tolist()
        first += d["first"].tolist()
    resets = [i for i, f in enumerate(first) if f] + [len(first)]
    out = []
    for a, b in zip(resets, resets[1:]):
        if b - a < 2 or b == len(first):
            continue  # the last episode may be unfinished
        pitch = [states[i][1] for i in range(a + 1, b)]
        # a row per step plus one per reset: 1 001 rows per 1 000-step episode
        step = round((start + a) * 1000 / 1001)
        out.append((step, sum(rewards[a + 1:b]), any(abs(p) > math.pi / 2 for p in pitch)))
    return out


def replay_table(run_dir):
    groups = defaultdict(list)
    for step, ret, turned in replay_episodes(run_dir):
        groups[step // 10_000].append((ret, turned))
    print("| env steps | training episodes | past a quarter turn | their mean return | the others' |")
    print("|---|---:|---:|---:|---:|")
    for k in sorted(groups):
        g = groups[k]
        t = [r for r, x in g if x]
        u = [r for r, x in g if not x]
        fmt = lambda v: f"{sum(v) / len(v):.0f}" if v else "–"
        print(f"| {k * 10}–{(k + 1) * 10}k | {len(g)} | {len(t)} | {fmt(t)} | {fmt(u)} |")


def summarise(trace):
    states = trace["states"]
    if not states or len(states[0]) != 17:
        raise SystemExit(f"episode {trace.get('episode')}: not cheetah-run's 17-dim state")
    pitch = [s[1] for s in states[1:]]
    speed = [s[8] for s in states[1:]]
    over = [abs(p) > math.pi / 2 for p in pitch]
    first = next((i for i, o in enumerate(over) if o), None)
    return {
        "episode": trace["episode"],
        "return": trace["return"],
        "mean_speed": sum(speed) / len(speed),
        "share_past_quarter_turn": sum(over) / len(over),
        "first_step_past_quarter_turn": first,
        "final_pitch": pitch[-1],
        "max_abs_pitch": max(abs(p) for p in pitch),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("traces", nargs="?", help="a file of `girl eval --record`")
    ap.add_argument("--json", help="write the per-episode rows here as well")
    ap.add_argument("--replay", metavar="RUN_DIR", help="the training episodes of a run's replay")
    a = ap.parse_args()
    if a.replay:
        return replay_table(a.replay)
    if not a.traces:
        ap.error("give a file of `girl eval --record`, or --replay RUN_DIR")
    with open(a.traces) as f:
        rows = [summarise(json.loads(line)) for line in f if line.strip()]
    if not rows:
        raise SystemExit(f"{a.traces}: no episodes")
    print("| episode | return | mean speed | steps past a quarter turn | first at step | final pitch |")
    print("|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        first = "–" if r["first_step_past_quarter_turn"] is None else r["first_step_past_quarter_turn"]
        print(f"| {r['episode']} | {r['return']:.1f} | {r['mean_speed']:.2f} | "
              f"{100 * r['share_past_quarter_turn']:.0f}% | {first} | {r['final_pitch']:.2f} |")
    sys.stdout.flush()
    turned = [r for r in rows if r["first_step_past_quarter_turn"] is not None]
    upright = [r for r in rows if r["first_step_past_quarter_turn"] is None]
    mean = lambda group, k: sum(r[k] for r in group) / len(group)
    for name, group in [("past a quarter turn at some step", turned), ("upright throughout", upright)]:
        if group:
            print(f"{name}: {len(group)} of {len(rows)} episodes, mean return "
                  f"{mean(group, 'return'):.1f}, mean speed {mean(group, 'mean_speed'):.2f}",
                  file=sys.stderr)
    if turned:
        firsts = sorted(r["first_step_past_quarter_turn"] for r in turned)
        print(f"first step past a quarter turn: median {firsts[len(firsts) // 2]}, "
              f"range {firsts[0]}–{firsts[-1]}", file=sys.stderr)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
