"""The Python side of girl-envs' gymnasium bridge (embedded with include_str!).

Every env is wrapped in a `Bridged` object with a fixed, small interface so that the Rust side
only converts float32/uint8 numpy arrays and plain Python scalars:

    reset(seed) -> (state | None, pixels | None, success | None)
    step(action) -> (state | None, pixels | None, reward, terminated, truncated, success | None)
"""
import os
import site
import sys


def add_venv(venv):
    """Puts the venv's site-packages on sys.path (the embedded interpreter is the base one)."""
    if not venv:
        return None
    v = "python%d.%d" % sys.version_info[:2]
    sp = os.path.join(venv, "lib", v, "site-packages")
    if os.path.isdir(sp):
        site.addsitedir(sp)
        return sp
    return None


add_venv(os.environ.get("VIRTUAL_ENV"))

import numpy as np  # noqa: E402  (after the venv is on sys.path)


def _f32(x):
    return np.ascontiguousarray(np.asarray(x, dtype=np.float32).reshape(-1))


def _flatten(obs):
    if isinstance(obs, dict):
        return _f32(np.concatenate([np.asarray(obs[k], dtype=np.float64).reshape(-1) for k in obs]))
    return _f32(obs)


def _resize(img, h, w):
    img = np.asarray(img)
    if img.shape[0] == h and img.shape[1] == w:
        return np.ascontiguousarray(img[..., :3].astype(np.uint8))
    ys = (np.arange(h) * img.shape[0] // h).clip(0, img.shape[0] - 1)
    xs = (np.arange(w) * img.shape[1] // w).clip(0, img.shape[1] - 1)
    return np.ascontiguousarray(img[ys][:, xs, :3].astype(np.uint8))


def _fast_render(model):
    """Shadows, reflections and multisampling off (about 10x faster offscreen rendering)."""
    try:
        model.vis.quality.shadowsize = 0
        model.vis.quality.offsamples = 0
        model.mat_reflectance[:] = 0
        model.light_castshadow[:] = 0
    except Exception:
        pass


class Background:
    """Natural-image distractors: one image and a crop per episode, the crop drifting."""

    def __init__(self, folder, h, w, moving=True):
        from skimage import io as skio
        files = []
        if folder:
            for f in sorted(os.listdir(folder)):
                if f.lower().endswith((".png", ".jpg", ".jpeg")):
                    files.append(os.path.join(folder, f))
        else:
            import skimage
            d = os.path.join(os.path.dirname(skimage.__file__), "data")
            for f in sorted(os.listdir(d)):
                if f.lower().endswith((".png", ".jpg", ".jpeg")):
                    files.append(os.path.join(d, f))
        self.images = []
        for f in files:
            try:
                im = skio.imread(f)
            except Exception:
                continue
            if im.ndim == 2:
                im = np.stack([im] * 3, -1)
            if im.ndim != 3 or im.shape[0] < 8 or im.shape[1] < 8:
                continue
            if im.dtype != np.uint8:
                im = (255 * (im.astype(np.float64) / max(1.0, float(im.max())))).astype(np.uint8)
            self.images.append(_resize(im, 2 * h, 2 * w))
        if not self.images:
            raise RuntimeError("no distractor images found in %s" % (folder or "skimage's data folder"))
        self.h, self.w, self.moving = h, w, moving
        self.rng = np.random.default_rng(0)

    def new_episode(self, seed):
        if seed is not None:
            self.rng = np.random.default_rng(seed ^ 0xB4C4)
        self.img = self.images[self.rng.integers(len(self.images))]
        self.off = self.rng.uniform(0, [self.h, self.w])
        self.vel = self.rng.uniform(-1.5, 1.5, size=2)

    def advance(self):
        if not self.moving:
            return
        self.off = self.off + self.vel
        for i, hi in enumerate((self.h, self.w)):
            if self.off[i] < 0 or self.off[i] > hi:
                self.vel[i] = -self.vel[i]
                self.off[i] = min(max(self.off[i], 0), hi)

    def crop(self):
        y, x = int(self.off[0]), int(self.off[1])
        return self.img[y:y + self.h, x:x + self.w]


class Bridged:
    """One env behind the fixed interface."""

    def __init__(self, kind, name, state, pixels, h, w, repeat, distractor, frames):
        self.kind, self.name = kind, name
        self.want_state, self.want_pixels = state, pixels
        self.h, self.w, self.repeat = h, w, max(1, repeat)
        self.background = None
        self.closed = False
        import gymnasium as gym
        if distractor and kind != "dmc":
            raise ValueError("distractor backgrounds need MuJoCo segmentation: only dmc/* ids support them")
        if kind == "gym":
            if name.startswith("dm_control/"):
                import shimmy  # registers dm_control/* (gymnasium imports no plugin by itself)
                gym.register_envs(shimmy)
            self.env = gym.make(name, **({"render_mode": "rgb_array"} if pixels else {}))
        elif kind == "dmc":
            import shimmy  # noqa: F401  (registers dm_control/*)
            from dm_control import suite
            gym.register_envs(shimmy)
            domain, _, task = name.partition("-")
            if (domain, task) not in suite.ALL_TASKS:
                near = sorted("%s-%s" % dt for dt in suite.ALL_TASKS if dt[0] == domain)
                raise ValueError("dmc/%s is not a DeepMind Control suite task (dmc/DOMAIN-TASK, "
                                 "as dm_control.suite.ALL_TASKS names them)%s" % (
                                     name, "; %s has: %s" % (domain, ", ".join(near)) if near else ""))
            kw = dict(render_mode="rgb_array", render_kwargs=dict(width=w, height=h, camera_id=0)) if pixels else {}
            self.env = gym.make("dm_control/%s-v0" % name, **kw)
            self.physics = self.env.unwrapped._env.physics
            _fast_render(self.physics.model.ptr if hasattr(self.physics.model, "ptr") else self.physics.model)
            if distractor:
                self.background = Background(frames or None, h, w)
                floor = []
                for i in range(self.physics.model.ngeom):
                    nm = self.physics.model.id2name(i, "geom") or ""
                    if nm in ("floor", "ground") or "floor" in nm:
                        floor.append(i)
                self.floor_geoms = np.array(floor, dtype=np.int64)
        elif kind == "adroit":
            import gymnasium_robotics
            gym.register_envs(gymnasium_robotics)
            ids = {"door": "AdroitHandDoor-v1", "hammer": "AdroitHandHammer-v1", "pen": "AdroitHandPen-v1"}
            self.env = gym.make(ids[name], render_mode="rgb_array", width=w, height=h) if pixels else gym.make(ids[name])
        elif kind == "mt10":
            import metaworld  # noqa: F401  (registers Meta-World/*)
            kw = dict(render_mode="rgb_array", camera_name="corner2", width=w, height=h) if pixels else {}
            self.env = gym.make("Meta-World/MT1", env_name=name, **kw)
        else:
            raise ValueError("unknown bridge kind %r" % kind)
        sp = self.env.action_space
        if not hasattr(sp, "low"):
            raise TypeError("%s has a %s action space; GIRL envs need a continuous Box" % (name, type(sp).__name__))
        self.act_low = _f32(sp.low)
        self.act_high = _f32(sp.high)
        obs_sp = self.env.observation_space
        if hasattr(obs_sp, "spaces"):
            self.obs_dim = int(sum(int(np.prod(s.shape)) for s in obs_sp.spaces.values()))
        else:
            self.obs_dim = int(np.prod(obs_sp.shape))
        spec = getattr(self.env, "spec", None)
        self.limit = getattr(spec, "max_episode_steps", None) if spec is not None else None
        if kind == "dmc":
            self.limit = getattr(self.env.unwrapped._env, "_step_limit", None) or self.limit
        if kind == "mt10":
            self.limit = 500
        if self.limit is not None:
            self.limit = -(-int(self.limit) // self.repeat)

    def _pixels(self):
        if not self.want_pixels:
            return None
        if self.kind == "dmc":
            frame = self.physics.render(self.h, self.w, camera_id=0)
            if self.background is not None:
                seg = self.physics.render(self.h, self.w, camera_id=0, segmentation=True)
                objid, objtype = seg[..., 0], seg[..., 1]
                bg = objid < 0
                if len(self.floor_geoms):
                    bg |= (objtype == 5) & np.isin(objid, self.floor_geoms)
                frame = frame.copy()
                frame[bg] = self.background.crop()[bg]
                self.last_mask = bg
            return _resize(frame, self.h, self.w)
        frame = self.env.render()
        if self.kind == "mt10":
            frame = np.flipud(frame)  # Meta-World's corner2 camera renders upside down
        return _resize(frame, self.h, self.w)

    def reset(self, seed):
        obs, info = self.env.reset(seed=seed)
        self.t = 0
        if self.background is not None:
            self.background.new_episode(seed)
        success = info.get("success") if isinstance(info, dict) else None
        self.ever_success = bool(success) if success is not None else None
        return (_flatten(obs) if self.want_state else None, self._pixels(), self.ever_success)

    def step(self, action):
        total = 0.0
        term = trunc = False
        obs = None
        success = None
        for _ in range(self.repeat):
            obs, r, term, trunc, info = self.env.step(np.asarray(action, dtype=np.float64 if self.kind == "mt10" else np.float32))
            total += float(r)
            if isinstance(info, dict) and "success" in info:
                s = bool(info["success"])
                self.ever_success = bool(self.ever_success) or s
                success = self.ever_success
            if term or trunc:
                break
        self.t += 1
        if self.limit is not None and self.t >= self.limit and not term:
            trunc = True
        if self.background is not None:
            self.background.advance()
        return (_flatten(obs) if self.want_state else None, self._pixels(), total, bool(term), bool(trunc), success)

    def close(self):
        self.closed = True
        try:
            self.env.close()
        except Exception:
            pass


def make(kind, name, state, pixels, h, w, repeat, distractor, frames):
    return Bridged(kind, name, state, pixels, h, w, repeat, distractor, frames)


def versions():
    import importlib.metadata as m
    out = {}
    for n in ["numpy", "gymnasium", "mujoco", "dm-control", "shimmy", "gymnasium-robotics", "metaworld", "scikit-image"]:
        try:
            out[n] = m.version(n)
        except Exception:
            out[n] = None
    return out
