#!/usr/bin/env python3
"""Does a cheetah-run world model see the turn-over coming? Open-loop rolls from before it.

    python3 scripts/flip_open_loop.py RUN_DIR TRACES.jsonl [--leads 10,25,50] [--after 100]
        [--open-loop target/release/examples/open_loop] [--json OUT.json]

TRACES is `girl eval --run-dir RUN_DIR --episodes N --record TRACES` of the same checkpoint (the
episodes scripts/cheetah_posture.py reads). For every episode whose torso turns past a quarter
turn at step F, and for every lead L, the example `open_loop` (built with `--features
gymnasium`) plays the same held-out episode, observes its first F − L steps and rolls the prior
on the episode's real actions to F + `--after`: once on the real grounding c_t, once on Ψ(h_t)
as imagination does. It compares the predicted reward over [F, F + after) with the real one,
and the predicted pitch (the normalised state[1], clipped by the state normaliser at ±10) with
the real one. Episodes that never turn over are the control: rolled the same way from the
flipped episodes' median F − L. Needs only plain Python.
"""
import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile


def flips(traces):
    """(episode, first step past a quarter turn or None) per recorded episode."""
    out = []
    for line in open(traces):
        t = json.loads(line)
        first = next((i for i, s in enumerate(t["states"]) if abs(s[1]) > math.pi / 2), None)
        out.append((t["episode"], first, t["return"]))
    return out


def roll(exe, run, episode, prefix, horizon, tmp):
    out = os.path.join(tmp, f"ep{episode}-p{prefix}")
    cmd = [exe, "--run", run, "--episode", str(episode), "--prefix", str(prefix),
           "--horizon", str(horizon), "--dims", "0", "--out", out]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return json.load(open(os.path.join(out, "open_loop.json")))


def window_stats(pred, start, length):
    """Real and predicted mean reward, and the share of steps with the (normalised) pitch at
    the clip (≥ 9.5), over rows [start, start + length) of the roll."""
    sl = slice(start, start + length)
    rr, rp = pred["reward_real"][sl], pred["reward_pred"][sl]
    sr = [s[1] for s in pred["state_real"][sl]]
    sp = [s[1] for s in pred["state_pred"][sl]]
    n = max(len(rr), 1)
    return {
        "reward_real": sum(rr) / n,
        "reward_pred": sum(rp) / n,
        "pitch_at_clip_real": sum(abs(x) >= 9.5 for x in sr) / n,
        "pitch_at_clip_pred": sum(abs(x) >= 9.5 for x in sp) / n,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run")
    ap.add_argument("traces")
    ap.add_argument("--leads", default="10,25,50")
    ap.add_argument("--after", type=int, default=100)
    ap.add_argument("--open-loop", default="target/release/examples/open_loop")
    ap.add_argument("--json")
    a = ap.parse_args()
    leads = [int(x) for x in a.leads.split(",")]
    eps = flips(a.traces)
    turned = [(e, f) for e, f, _ in eps if f is not None and f - max(leads) >= 5 and f + a.after <= 1000]
    upright = [e for e, f, _ in eps if f is None]
    if not turned:
        sys.exit("no episode turns over far enough from both ends")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for lead in leads:
            median_start = int(statistics.median(f for _, f in turned)) - lead
            cases = [(e, f - lead, "turned") for e, f in turned]
            cases += [(e, median_start, "upright") for e in upright]
            for e, prefix, kind in cases:
                ol = roll(a.open_loop, a.run, e, prefix, lead + a.after, tmp)
                for p in ol["predictions"]:
                    st = window_stats(p, lead, a.after)
                    before = window_stats(p, 0, lead)
                    rows.append({"episode": e, "kind": kind, "lead": lead, "prefix": prefix,
                                 "grounding": p["grounding"], **st,
                                 "reward_real_before": before["reward_real"],
                                 "reward_pred_before": before["reward_pred"]})
            print(f"lead {lead}: {len(cases)} rolls", file=sys.stderr)
    print(f"{a.run}: {len(turned)} episodes turned over (first step past a quarter turn), "
          f"{len(upright)} upright; reward and pitch over the {a.after} steps from the turn")
    print("| lead L | grounding | episodes | real reward | predicted | real pitch at the clip | predicted |")
    print("|---:|---|---|---:|---:|---:|---:|")
    for lead in leads:
        for g in ("real", "semantic"):
            for kind in ("turned", "upright"):
                sel = [r for r in rows if r["lead"] == lead and r["grounding"] == g and r["kind"] == kind]
                if not sel:
                    continue
                m = lambda k: sum(r[k] for r in sel) / len(sel)
                print(f"| {lead} | {g} | {kind} ({len(sel)}) | {m('reward_real'):.3f} | "
                      f"{m('reward_pred'):.3f} | {m('pitch_at_clip_real'):.2f} | {m('pitch_at_clip_pred'):.2f} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"run": a.run, "traces": a.traces, "after": a.after, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
