"""Open-loop predictions of every finished run of a learning-curve suite, in one JSON.

For each GIRL or Dreamer run under OUT/runs/<method>/<task>/seed-N that finished (result.json)
and kept its checkpoint, runs `examples/open_loop.rs --episodes N` (50 steps on the real actions
after a 5-step prefix, on N held-out episodes; docs/benchmarks.md, "Why GIRL fell behind") and
writes one record per run: the final returns (10 episodes from the run's result.json, 100
from its final-eval.json where `learning-curves.sh --final-evals` wrote one) and, for each
grounding the model is rolled on (`real`: the grounder's c_t, as the filter and DFM see it;
`semantic`: Psi(h_t), as imagination rolls it), the state error, drift and reward error as
[mean, std] over the episodes.

    cargo build --release --features gymnasium --example open_loop
    python scripts/open_loop_table.py --out runs/learning_curves_sp1 \
        --json docs/results/learning-curves-sp1/open-loop.json

A run without a checkpoint (restored from a snapshot's small files) is skipped and named on
stderr; a failed roll stops the script with the tool's log.
"""

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="the suite's OUT")
    ap.add_argument("--json", type=Path, required=True, help="where to write the table")
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument(
        "--exe",
        type=Path,
        default=ROOT / "target/release/examples/open_loop",
        help="the open_loop example's binary",
    )
    args = ap.parse_args()
    if not args.exe.exists():
        sys.exit(f"no {args.exe}: cargo build --release --features gymnasium --example open_loop")
    rows = []
    for res in sorted((args.out / "runs").glob("*/*/seed-*/result.json")):
        run = res.parent
        result = json.loads(res.read_text())
        if not (run / "checkpoints" / "LATEST").exists():
            print(f"skipped {run}: no checkpoint", file=sys.stderr)
            continue
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [str(args.exe), "--run", str(run), "--episodes", str(args.episodes), "--out", tmp]
            done = subprocess.run(cmd, capture_output=True, text=True)
            if done.returncode != 0:
                sys.exit(f"{' '.join(cmd)} failed:\n{done.stderr}")
            summary = json.loads((Path(tmp) / "summary.json").read_text())
        final = run / "final-eval.json"
        row = {
            "method": result["method"],
            "task": result["task"],
            "seed": result["seed"],
            "final_return_10": result["final_return"],
            "final_return_100": json.loads(final.read_text())["eval_return"]
            if final.exists()
            else None,
        }
        for s in summary:
            g = s["grounding"]
            for k in ("state_mse", "drift", "reward_mse"):
                row[f"{g}_{k}"] = s[k]
        row["episodes"] = args.episodes
        rows.append(row)
        print(
            f"{row['method']} {row['task']} seed {row['seed']}: state {row['real_state_mse'][0]:.3f} / "
            f"{row['semantic_state_mse'][0]:.3f}, drift {row['real_drift'][0]:.2f} / "
            f"{row['semantic_drift'][0]:.2f} (real / semantic)"
        )
    args.json.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.json.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(rows, indent=2) + "\n")
    tmp.replace(args.json)
    print(f"wrote {args.json} ({len(rows)} runs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
