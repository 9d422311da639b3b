#!/usr/bin/env python3
"""Evaluates the saved model of a scripts/sac_peer.py run on more held-out episodes than its
curve did, the way `girl eval` evaluates one of our runs: the same bridge env and the same
held-out episode seeds (evaluation episode e of seed s is reset with sac_peer's eval_seed(s, e),
so the first --eval-episodes of them are the ones of the run's curve).

    .venv/bin/python scripts/sac_eval.py --run runs/learning_curves/peers/SAC/dmc_finger-turn_hard/seed-0 \\
        --episodes 100 [--policy greedy|sample|random] > eval.json

--policy: as sac_peer.evaluate, which plays the episodes: greedy is model.predict(obs,
deterministic=True) (the protocol's), sample the actor's samples (deterministic=False, as SAC
trains), random uniform actions of the action box (NumPy seeded with the run's seed). Prints
one JSON object in `girl eval`'s layout: "eval_return" (the mean), "return_task0_ep<E>" for
every episode, plus "method", "task", "seed", "env_steps" (of the model), "episodes" and
"policy". Reads the run's curve.json for the task and seed; fails with a
message and exit status 2 if the run directory has no curve.json or sac.zip.
"""
import argparse
import importlib.util
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent


def load_peer():
    path = ROOT / "scripts" / "sac_peer.py"
    spec = importlib.util.spec_from_file_location("sac_peer", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="a sac_peer.py run directory (its --out)")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--policy", choices=("greedy", "sample", "random"), default="greedy")
    a = p.parse_args(sys.argv[1:] if argv is None else argv)
    peer = load_peer()
    run = pathlib.Path(a.run)
    curve_path, model_path = run / "curve.json", run / "sac.zip"
    for f in (curve_path, model_path):
        if not f.is_file():
            peer.fail("%s is missing: not a sac_peer.py run directory" % f)
    if a.episodes <= 0:
        peer.fail("--episodes must be >= 1 (got %d)" % a.episodes)
    curve = json.loads(curve_path.read_text())
    task, seed = curve["task"], int(curve["seed"])
    kind, _, name = task.partition("/")

    import torch
    torch.set_num_threads(1)
    import torch._dynamo  # noqa: F401  (before dm_control's GL libraries, as sac_peer.py does)
    from stable_baselines3 import SAC

    bridge = peer.load_bridge()
    env = peer.make_env_class()(bridge.make(kind, name, True, False, 64, 64, 1, False, None))
    model = SAC.load(model_path, device=curve.get("device", "cpu"))
    returns, mean = peer.evaluate(model, env, seed, a.episodes, a.policy)
    env.close()
    out = {"method": "SAC", "task": task, "seed": seed, "env_steps": int(model.num_timesteps),
           "episodes": a.episodes, "policy": a.policy,
           "eval_return": mean, "return_task0": mean}
    out.update({"return_task0_ep%d" % e: r for e, r in enumerate(returns)})
    print(json.dumps(out, indent=2, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
