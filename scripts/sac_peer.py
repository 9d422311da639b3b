#!/usr/bin/env python3
"""A reference learner that is not ours: stable-baselines3 SAC with its default hyperparameters,
run on the envs of girl-envs' gymnasium bridge and evaluated by the protocol of our trainer.

    .venv/bin/python scripts/sac_peer.py --task dmc/cheetah-run --seed 0 --steps 100000 \\
        --eval-every 10000 --eval-episodes 10 --out runs/sac/cheetah-run/0

Install first: `bash scripts/setup-python.sh --with-sac` (scripts/requirements-sac.txt).

Env. The bridge module girl-envs/src/gym/bridge.py is loaded by path and every env is built
with its make(kind, name, state=True, pixels=False, 64, 64, repeat=1, distractor=False, None),
the same Python objects our Rust side drives; `--task` is an id of ours: dmc/DOMAIN-TASK,
gym/ID, adroit/NAME or mt10/NAME (the bridge checks that the env exists). Observations are the
flattened float32 state, Box(-inf, inf, (obs_dim,)); actions Box(act_low, act_high), clipped
into it as our side does. An episode is truncated at the bridge's `limit` steps (unless it
terminated), as in girl-envs; SB3's replay buffer treats truncation as a time limit, not a
terminal (handle_timeout_termination, its default).

Seeds (the trainer's episode_seed and girl-envs' fold_seed). Training episode k (from 0) is
reset with fold((seed * 1000003 + k) mod 2^64); evaluation episode e with
fold((seed * 1000003 + (2^64 - 1) // 2 + e) mod 2^64) on a separate env instance, the same
held-out seeds at every evaluation. `SAC(seed=seed)` seeds Python's, NumPy's and torch's RNGs.

SAC: stable_baselines3.SAC("MlpPolicy", env, seed=seed, verbose=0) and nothing else, i.e. the
defaults of SB3 2.9.2: learning_rate 3e-4 (Adam, constant), buffer_size 1e6, batch_size 256,
learning_starts 100 (uniform random actions before), tau 0.005, gamma 0.99, train_freq 1 step,
gradient_steps 1, n_steps 1, ent_coef "auto" (learned, initial 1.0) with target_entropy
"auto" (-dim(A)), target_update_interval 1, no gSDE, no action noise, MlpPolicy with
net_arch [256, 256] (ReLU) for the actor and each of 2 critics. The exact values are read back
from the model into "hyperparameters" of curve.json. The only non-hyperparameter choices here:
torch.set_num_threads(1) (runs are sharded one per core) and --device (cpu unless told).

Protocol. At every multiple of --eval-every env steps (the first at --eval-every, the last at
--steps), --eval-episodes greedy episodes (model.predict(obs, deterministic=True)) are played
and their undiscounted returns recorded. Between evaluations the model trains in chunks of
model.learn(eval_every, reset_num_timesteps=False): the training episode in progress carries
over from one chunk to the next.

Output (in --out): curve.json after every evaluation, written atomically:
    {"method": "SAC", "task", "seed", "env_steps" (trained so far), "steps" (the target),
     "wall_s" (training + evaluation seconds over all sessions), "evals": [{"env_step",
     "returns", "mean", "wall_s"}], "hyperparameters", "versions", ...}
and result.json, the same plus "final_return" (the mean of the last evaluation), once the run
is finished. Checkpoint files beside them: sac.zip (model.save), replay.pkl
(model.save_replay_buffer: the whole 1e6-row buffer, about 170 MB for cheetah's 17-dim state),
rng.pkl (Python/NumPy/torch RNG states, the training episode counter). Each is written to a
temporary name, fsynced and renamed; curve.json last, so it never points past the saved model.

Resume: rerun the same command. With result.json present the run is done (exit 0). With
curve.json present and env_steps < steps, the model, replay buffer and RNG states are loaded and
training continues from env_steps; the training env restarts at an episode boundary (the next
episode's seed). With --eval-every a multiple of the episode length (1000 steps on DMC) every
checkpoint falls on an episode boundary, nothing is lost, and a resumed run repeats the
uninterrupted one exactly (on the same machine and thread count). A larger --steps than
recorded extends an unfinished run; task, seed, eval-every, eval-episodes and device must match.

Signals: SIGTERM and SIGINT stop training at the next env step (an SB3 callback) or between
evaluation episodes, without writing anything: the run relies on its last checkpoint, and the
work since then (at most one --eval-every chunk) is redone on resume. A signal that arrives while
a checkpoint is being written lets it finish first. Exit status 128 + the signal number.
"""
import argparse
import importlib.metadata
import importlib.util
import json
import os
import pathlib
import pickle
import random
import signal
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

ROOT = pathlib.Path(__file__).resolve().parent.parent
BRIDGE = ROOT / "girl-envs" / "src" / "gym" / "bridge.py"
KINDS = ("dmc", "gym", "adroit", "mt10")
M64 = (1 << 64) - 1


def fold_seed(s):
    """girl-envs' fold_seed: a u64 seed folded into 32 bits (below 2^32 unchanged)."""
    s &= M64
    if s <= 0xFFFFFFFF:
        return s
    z = s
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & M64
    return (z ^ (z >> 31)) >> 32


def episode_seed(seed, episode):
    """The trainer's episode_seed (wrapping u64 arithmetic), folded as the bridge env does."""
    return fold_seed((seed * 1_000_003 + episode) & M64)


def train_seed(seed, episode):
    return episode_seed(seed, episode)


def eval_seed(seed, index):
    return episode_seed(seed, M64 // 2 + index)


class Stop(Exception):
    pass


STOP = {"signal": None}


def on_signal(signum, _frame):
    if STOP["signal"] is None:
        print("sac_peer: %s received: stopping; the last checkpoint stands"
              % signal.Signals(signum).name, file=sys.stderr, flush=True)
    STOP["signal"] = signum


def fail(msg, code=2):
    print("sac_peer: " + msg, file=sys.stderr, flush=True)
    sys.exit(code)


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True, help="dmc/DOMAIN-TASK, gym/ID, adroit/NAME or mt10/NAME")
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--steps", type=int, required=True, help="env steps to train (a multiple of --eval-every)")
    p.add_argument("--eval-every", type=int, default=10000)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--out", required=True, help="the run's directory (created; rerun to resume)")
    p.add_argument("--device", default="cpu", help="torch device for SB3 (cpu, cuda, auto); default cpu")
    a = p.parse_args(argv)
    kind, sep, name = a.task.partition("/")
    if not sep or kind not in KINDS or not name:
        fail("--task %r: expected KIND/NAME with KIND one of %s (dmc/cheetah-run, gym/Pendulum-v1)"
             % (a.task, ", ".join(KINDS)))
    if kind == "dmc" and name.endswith("-D"):
        fail("--task %r: distractor ids only change pixels; sac_peer learns from state, use dmc/%s"
             % (a.task, name[:-2].lower()))
    if not 0 <= a.seed <= M64:
        fail("--seed must be in 0..2^64-1 (got %d)" % a.seed)
    if a.eval_every <= 0:
        fail("--eval-every must be >= 1 (got %d)" % a.eval_every)
    if a.steps <= 0 or a.steps % a.eval_every != 0:
        fail("--steps must be a positive multiple of --eval-every (got %d and %d)" % (a.steps, a.eval_every))
    if a.eval_episodes <= 0:
        fail("--eval-episodes must be >= 1 (got %d)" % a.eval_episodes)
    a.kind, a.name = kind, name
    return a


def load_bridge():
    spec = importlib.util.spec_from_file_location("girl_bridge", BRIDGE)
    if spec is None or not BRIDGE.is_file():
        fail("the bridge module is not at %s" % BRIDGE, 1)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def make_env_class():
    import gymnasium as gym
    import numpy as np

    class BridgeEnv(gym.Env):
        """A bridge env (bridge.Bridged) as a gymnasium.Env for SB3. With `seeds` set, every
        reset ignores the seed it is given and uses seeds(episode), episode counting from
        `next_episode`."""

        metadata = {"render_modes": []}

        def __init__(self, bridged, seeds=None, next_episode=0):
            self.b = bridged
            self.seeds = seeds
            self.next_episode = next_episode
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, (int(bridged.obs_dim),), np.float32)
            self.low = np.asarray(bridged.act_low, dtype=np.float32)
            self.high = np.asarray(bridged.act_high, dtype=np.float32)
            self.action_space = gym.spaces.Box(self.low, self.high, dtype=np.float32)
            self.limit = bridged.limit
            self.t = 0

        def reset(self, *, seed=None, options=None):
            if self.seeds is not None:
                seed = self.seeds(self.next_episode)
                self.next_episode += 1
            super().reset(seed=seed)
            state, _, success = self.b.reset(seed)
            self.t = 0
            return self._obs(state), ({} if success is None else {"success": bool(success)})

        def step(self, action):
            a = np.clip(np.asarray(action, dtype=np.float32).reshape(self.low.shape), self.low, self.high)
            state, _, reward, term, trunc, success = self.b.step(a)
            self.t += 1
            if self.limit is not None and self.t >= self.limit and not term:
                trunc = True
            info = {} if success is None else {"success": bool(success)}
            return self._obs(state), float(reward), bool(term), bool(trunc), info

        def resume_episode(self):
            """The episode a resumed run starts with: the next one, or the one just reset if it
            has no step yet (so that a checkpoint at an episode boundary loses no seed)."""
            if self.seeds is None:
                return 0
            return self.next_episode if self.t > 0 else max(0, self.next_episode - 1)

        def _obs(self, state):
            o = np.asarray(state, dtype=np.float32).reshape(-1)
            if not np.all(np.isfinite(o)):
                raise RuntimeError("%s returned a non-finite observation at step %d" % (self.b.name, self.t))
            return o

        def close(self):
            self.b.close()

    return BridgeEnv


def fsync_path(path):
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def replace_atomically(tmp, final):
    fsync_path(tmp)
    os.replace(tmp, final)
    fsync_path(os.path.dirname(os.path.abspath(final)) or ".")


def write_json(path, obj):
    tmp = str(path) + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    replace_atomically(tmp, path)


def write_pickle(path, obj):
    tmp = str(path) + ".tmp"
    with open(tmp, "wb") as f:
        pickle.dump(obj, f, protocol=pickle.HIGHEST_PROTOCOL)
    replace_atomically(tmp, path)


def rng_state(model, train_env):
    import numpy as np
    import torch
    return {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
        "action_space": model.action_space.np_random.bit_generator.state,
        "num_timesteps": int(model.num_timesteps),
        "next_episode": int(train_env.resume_episode()),
    }


def set_rng_state(model, st):
    import numpy as np
    import torch
    random.setstate(st["python"])
    np.random.set_state(st["numpy"])
    torch.set_rng_state(st["torch"])
    if st.get("cuda") is not None and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(st["cuda"])
    model.action_space.np_random.bit_generator.state = st["action_space"]


def hyperparameters(model):
    lr = model.learning_rate
    pol = model.policy
    return {
        "policy": "MlpPolicy",
        "learning_rate": lr if isinstance(lr, (int, float)) else repr(lr),
        "optimizer": type(pol.actor.optimizer).__name__,
        "buffer_size": int(model.buffer_size),
        "batch_size": int(model.batch_size),
        "learning_starts": int(model.learning_starts),
        "tau": float(model.tau),
        "gamma": float(model.gamma),
        "train_freq": [int(model.train_freq.frequency), str(model.train_freq.unit.value)],
        "gradient_steps": int(model.gradient_steps),
        "n_steps": int(getattr(model, "n_steps", 1)),
        "ent_coef": model.ent_coef if isinstance(model.ent_coef, str) else float(model.ent_coef),
        "target_entropy": float(model.target_entropy),
        "target_update_interval": int(model.target_update_interval),
        "use_sde": bool(model.use_sde),
        "action_noise": None if model.action_noise is None else repr(model.action_noise),
        "optimize_memory_usage": bool(model.optimize_memory_usage),
        "handle_timeout_termination": bool(getattr(model.replay_buffer, "handle_timeout_termination", False)),
        "net_arch": pol.net_arch,
        "activation_fn": pol.actor.activation_fn.__name__ if hasattr(pol.actor, "activation_fn") else None,
        "n_critics": int(pol.critic.n_critics),
        "policy_kwargs": {k: repr(v) for k, v in (model.policy_kwargs or {}).items()},
    }


def versions(bridge):
    out = {}
    for n in ["stable_baselines3", "torch", "numpy", "gymnasium", "mujoco", "dm_control", "shimmy"]:
        try:
            out[n] = importlib.metadata.version(n)
        except Exception:
            out[n] = None
    out["python"] = "%d.%d.%d" % sys.version_info[:3]
    try:
        b = bridge.versions()
        for k, v in b.items():
            out.setdefault(k.replace("-", "_"), v)
    except Exception:
        pass
    return out


def evaluate(model, env, seed, episodes, policy="greedy"):
    """Returns on the held-out episodes (the same seeds every time), and their mean. policy:
    "greedy" is model.predict(obs, deterministic=True) (the protocol's), "sample" the actor's
    samples (deterministic=False, as SAC trains), "random" uniform actions of the action box
    (NumPy seeded with the run's seed)."""
    import numpy as np
    if policy not in ("greedy", "sample", "random"):
        raise ValueError("policy must be greedy, sample or random (got %r)" % policy)
    rng = np.random.default_rng(seed)
    returns = []
    for e in range(episodes):
        if STOP["signal"] is not None:
            raise Stop()
        obs, _ = env.reset(seed=eval_seed(seed, e))
        total, done = 0.0, False
        while not done:
            if policy == "random":
                action = rng.uniform(env.low, env.high).astype(np.float32)
            else:
                action, _ = model.predict(obs, deterministic=policy == "greedy")
            obs, r, term, trunc, _ = env.step(action)
            total += r
            done = term or trunc
            if env.limit is None and env.t > 10_000_000:
                raise RuntimeError("an evaluation episode ran 10^7 steps without ending")
        returns.append(float(total))
    return returns, float(np.mean(returns))


def main(argv=None):
    a = parse_args(sys.argv[1:] if argv is None else argv)
    out = pathlib.Path(a.out)
    curve_path, result_path = out / "curve.json", out / "result.json"
    model_path, replay_path, rng_path = out / "sac.zip", out / "replay.pkl", out / "rng.pkl"

    if result_path.exists():
        res = json.loads(result_path.read_text())
        if res.get("steps") != a.steps or res.get("task") != a.task or res.get("seed") != a.seed:
            fail("%s holds a finished run (%s seed %s, %s steps), not this one (%s seed %d, %d steps)"
                 % (result_path, res.get("task"), res.get("seed"), res.get("steps"), a.task, a.seed, a.steps))
        print("sac_peer: %s seed %d is done (%d env steps, final return %.1f): %s"
              % (a.task, a.seed, res["env_steps"], res["final_return"], result_path), flush=True)
        return 0

    curve = None
    if curve_path.exists():
        curve = json.loads(curve_path.read_text())
        for key, want in (("task", a.task), ("seed", a.seed), ("eval_every", a.eval_every),
                          ("eval_episodes", a.eval_episodes), ("device", a.device)):
            if curve.get(key) != want:
                fail("%s was written for %s=%r, not %r: use a new --out" % (curve_path, key, curve.get(key), want))
        if a.steps < curve["env_steps"]:
            fail("%s has trained %d env steps already, more than --steps %d"
                 % (curve_path, curve["env_steps"], a.steps))
        for p in (model_path, replay_path):
            if not p.exists():
                fail("%s says %d env steps but %s is missing" % (curve_path, curve["env_steps"], p), 1)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    import numpy as np  # noqa: F401
    import torch
    torch.set_num_threads(1)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass
    # torch._dynamo imports triton (PyPI's Linux torch has it); loaded after dm_control's GL
    # libraries (EGL or OSMesa), libtriton crashes the process with a segfault on import, so it
    # goes first (the optimizer SB3 builds would import it later)
    import torch._dynamo  # noqa: F401
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    bridge = load_bridge()
    BridgeEnv = make_env_class()
    try:
        train_b = bridge.make(a.kind, a.name, True, False, 64, 64, 1, False, None)
        eval_b = bridge.make(a.kind, a.name, True, False, 64, 64, 1, False, None)
    except Exception as e:  # unknown ids: ValueError from the bridge, gymnasium.error.* from gym.make
        fail("--task %s: %s: %s" % (a.task, type(e).__name__, e))
    if not train_b.obs_dim:
        fail("--task %s has no state observation" % a.task)
    train_env = BridgeEnv(train_b, seeds=lambda k: train_seed(a.seed, k))
    eval_env = BridgeEnv(eval_b)

    if curve is None:
        out.mkdir(parents=True, exist_ok=True)
        model = SAC("MlpPolicy", train_env, seed=a.seed, verbose=0, device=a.device)
        done_steps, evals, train_s, eval_s, sessions = 0, [], 0.0, 0.0, 0
    else:
        model = SAC.load(model_path, env=train_env, device=a.device)
        model.load_replay_buffer(replay_path)
        done_steps, evals = int(curve["env_steps"]), list(curve["evals"])
        train_s, eval_s = float(curve.get("train_s", 0.0)), float(curve.get("eval_s", 0.0))
        sessions = int(curve.get("sessions", 1))
        st = pickle.loads(rng_path.read_bytes()) if rng_path.exists() else None
        if model.num_timesteps != done_steps:
            fail("%s is at %d env steps, %s at %d (interrupted while checkpointing?): remove the run "
                 "directory, or restore a consistent checkpoint" % (model_path, model.num_timesteps,
                                                                  curve_path, done_steps), 1)
        if st is not None and st["num_timesteps"] == done_steps:
            set_rng_state(model, st)
            train_env.next_episode = int(st["next_episode"])
        else:
            # no RNG states for this step: a fresh but deterministic stream
            random.seed(train_seed(a.seed, done_steps))
            np.random.seed(train_seed(a.seed, done_steps))
            torch.manual_seed(train_seed(a.seed, done_steps))
            train_env.next_episode = int(curve.get("train_episodes", 0))
            print("sac_peer: no RNG states for env step %d; reseeded" % done_steps, file=sys.stderr)
        rb = model.replay_buffer
        if rb.size() != min(done_steps, rb.buffer_size):
            fail("%s holds %d transitions, expected %d" % (replay_path, rb.size(), min(done_steps, rb.buffer_size)), 1)
        print("sac_peer: resuming %s seed %d at env step %d/%d (training episode %d)"
              % (a.task, a.seed, done_steps, a.steps, train_env.next_episode), flush=True)
    sessions += 1

    class StopOnSignal(BaseCallback):
        def _on_step(self):
            return STOP["signal"] is None

    hp = hyperparameters(model)
    vers = versions(bridge)

    def record(env_steps):
        return {
            "method": "SAC",
            "task": a.task,
            "seed": a.seed,
            "env_steps": env_steps,
            "steps": a.steps,
            "eval_every": a.eval_every,
            "eval_episodes": a.eval_episodes,
            "wall_s": round(train_s + eval_s, 3),
            "train_s": round(train_s, 3),
            "eval_s": round(eval_s, 3),
            "sessions": sessions,
            "train_episodes": train_env.resume_episode(),
            "episode_limit": train_env.limit,
            "device": a.device,
            "torch_threads": torch.get_num_threads(),
            "evals": evals,
            "hyperparameters": hp,
            "versions": vers,
        }

    def exit_on_signal():
        if STOP["signal"] is not None:
            print("sac_peer: stopped; resume from env step %d by rerunning the command" % done_steps,
                  file=sys.stderr, flush=True)
            sys.exit(128 + STOP["signal"])

    callback = StopOnSignal()
    try:
        while done_steps < a.steps:
            target = (done_steps // a.eval_every + 1) * a.eval_every
            chunk = target - done_steps
            t0 = time.perf_counter()
            model.learn(total_timesteps=chunk, reset_num_timesteps=False,
                        callback=callback, progress_bar=False)
            t1 = time.perf_counter()
            exit_on_signal()
            if model.num_timesteps != target:
                fail("SB3 stopped at %d env steps, expected %d" % (model.num_timesteps, target), 1)
            returns, mean = evaluate(model, eval_env, a.seed, a.eval_episodes)
            t2 = time.perf_counter()
            train_s += t1 - t0
            eval_s += t2 - t1
            # the checkpoint: model, replay, RNG states, then curve.json (signals wait for it)
            model.save(str(model_path) + ".tmp")
            replace_atomically(str(model_path) + ".tmp", model_path)
            model.save_replay_buffer(str(replay_path) + ".tmp")
            replace_atomically(str(replay_path) + ".tmp", replay_path)
            write_pickle(rng_path, rng_state(model, train_env))
            evals.append({"env_step": target, "returns": returns, "mean": mean,
                          "wall_s": round(train_s + eval_s, 3)})
            done_steps = target
            write_json(curve_path, record(done_steps))
            print("sac_peer: %s seed %d  env step %d/%d  mean return %.1f  %.1f steps/s training  "
                  "(eval %.1f s)" % (a.task, a.seed, target, a.steps, mean, chunk / max(t1 - t0, 1e-9),
                                     t2 - t1), flush=True)
            exit_on_signal()
    except Stop:
        exit_on_signal()

    res = record(done_steps)
    res["final_return"] = evals[-1]["mean"]
    write_json(result_path, res)
    print("sac_peer: %s seed %d finished: final return %.1f after %d env steps (%.0f s)"
          % (a.task, a.seed, res["final_return"], done_steps, res["wall_s"]), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
