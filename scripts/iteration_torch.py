#!/usr/bin/env python3
"""One full training iteration of the GIRL agent in PyTorch, for `wall_clock --bench`.

The world-model step is girl-rssm's PyTorch model (girl-rssm/scripts/rssm_torch.py: the same
layers, losses, clip and Adam as girl-rssm). After it, as `girl::agent::Agent::update` does:

* grounding: the Dreamer-style baseline feeds a learned constant c (GIRL-NoGround's); GIRL runs
  the MSAE (pre-norm Transformer encoder over windows of W states ending at each of the B*T
  positions, one masked pass that gives c~ (mean over the window) and the masked L2
  reconstruction loss, projection + LayerNorm), trained with the world model;
* imagination from all B*T posterior states for H steps on the world model with its weights
  frozen (requires_grad off: the actor's gradients reach its actions through the dynamics, the
  world model gets none): tanh-Gaussian actor sample, GRU step, c^ = Psi(h), the K prior members
  on c^, a member drawn uniformly per row, reward and continue heads, the EIG bonus
  (Bhattacharyya pairwise bound, weight `--intrinsic`) added to the rewards;
* the actor-critic: two-layer ELU MLPs with spectrally normalised heads (one power iteration),
  lambda-returns, DreamerV3's percentile return scale, the actor by dynamics backprop with its
  entropy bonus and discount weights, the critic regressing the returns with the slow-critic
  regulariser; Adam + global-norm clip 100 for each; the slow critic's EMA.

`--device cuda[:N]` runs it on a GPU (every tensor made there through torch.set_default_device;
each phase's clock reads after torch.cuda.synchronize()).

Prints one JSON line with per-iteration times (ms) of each phase and their medians.
"""
import argparse
import json
import math
import os
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "girl-rssm", "scripts"))
from rssm_torch import Rssm  # noqa: E402


class SpectralHead(nn.Module):
    def __init__(self, i, o):
        super().__init__()
        self.lin = nn.Linear(i, o)
        self.register_buffer("u", torch.randn(o))

    def forward(self, x, train):
        w = self.lin.weight
        with torch.no_grad():
            v = F.normalize(w.t() @ self.u, dim=0, eps=1e-12)
            u = F.normalize(w @ v, dim=0, eps=1e-12)
            if train:
                self.u.copy_(u)
        sigma = u @ (w @ v)
        return F.linear(x, w / sigma, self.lin.bias)


class Mlp(nn.Module):
    def __init__(self, i, h, o):
        super().__init__()
        self.l0, self.l1, self.head = nn.Linear(i, h), nn.Linear(h, h), SpectralHead(h, o)

    def forward(self, x, train=False):
        return self.head(F.elu(self.l1(F.elu(self.l0(x)))), train)


class Msae(nn.Module):
    def __init__(self, a):
        super().__init__()
        d = a.msae_d
        self.a = a
        self.embed = nn.Linear(a.state_dim, d)
        self.mask_token = nn.Parameter(torch.zeros(d))
        layer = nn.TransformerEncoderLayer(d, a.msae_heads, a.msae_ff, dropout=0.0,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.enc = nn.TransformerEncoder(layer, a.msae_layers, enable_nested_tensor=False)
        self.ln_f = nn.LayerNorm(d)
        self.head = nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Linear(d, a.state_dim))
        self.proj = nn.Linear(d, a.grounding)
        self.proj_ln = nn.LayerNorm(a.grounding)
        pos = torch.arange(a.msae_window).unsqueeze(1) / (10000 ** (torch.arange(d) // 2 * 2 / d))
        self.register_buffer("pos", torch.where(torch.arange(d) % 2 == 0, pos.sin(), pos.cos()))

    def forward(self, windows):
        """c [N, d_g] from the masked windows and the masked reconstruction loss."""
        m = (torch.rand(windows.shape[:2]) < self.a.msae_mask).float().unsqueeze(2)
        x = self.embed(windows)
        x = x * (1 - m) + m * self.mask_token + self.pos
        h = self.ln_f(self.enc(x))
        recon = self.head(h)
        loss = ((recon - windows).pow(2).sum(2) * m.squeeze(2)).sum() / m.sum().clamp(min=1)
        return self.proj_ln(self.proj(h.mean(1))), loss


def eig_bhattacharyya(pm, ps):
    """Kolchinsky-Tracey pairwise excess with the Bhattacharyya distance: [K, ...] -> [...]."""
    K = pm.shape[0]
    mi, si, mj, sj = pm.unsqueeze(1), ps.unsqueeze(1), pm.unsqueeze(0), ps.unsqueeze(0)
    s = 0.5 * (si.pow(2) + sj.pow(2))
    db = ((mi - mj).pow(2) / (8 * s) + 0.5 * (s.log() - si.log() - sj.log())).sum(-1)
    return -(torch.logsumexp(-db - math.log(K), 1)).mean(0)


def lambda_returns(rew, cont, values, gamma, lam):
    nxt, out = values[-1], []
    for t in reversed(range(rew.shape[0])):
        nxt = rew[t] + gamma * cont[t] * ((1 - lam) * values[t + 1] + lam * nxt)
        out.append(nxt)
    return torch.stack(out[::-1])


class ReturnNorm:
    def __init__(self, decay=0.99):
        self.decay, self.lo, self.hi = decay, None, None

    def update(self, ret):
        q = torch.quantile(ret.detach().flatten(), torch.tensor([0.05, 0.95]))
        lo, hi = q[0].item(), q[1].item()
        self.lo = lo if self.lo is None else self.decay * self.lo + (1 - self.decay) * lo
        self.hi = hi if self.hi is None else self.decay * self.hi + (1 - self.decay) * hi
        return max(1.0, self.hi - self.lo)


def main():
    p = argparse.ArgumentParser()
    for name, default in [("batch", 50), ("seq", 50), ("state-dim", 17), ("action-dim", 6),
                          ("deter", 512), ("stoch", 32), ("hidden", 512), ("embed", 512),
                          ("grounding", 128), ("ensemble", 5), ("proj-hidden", 128),
                          ("ac-hidden", 512), ("horizon", 15), ("msae-window", 16), ("msae-d", 64),
                          ("msae-heads", 4), ("msae-layers", 4), ("msae-ff", 256),
                          ("iters", 3), ("warmup", 1), ("threads", 2)]:
        p.add_argument("--" + name, type=int, default=default)
    for name, default in [("min-std", 0.1), ("free-nats", 1.0), ("kl-balance", 0.8),
                          ("msae-mask", 0.4), ("intrinsic", 0.01), ("wm-lr", 6e-4),
                          ("actor-lr", 8e-5), ("critic-lr", 8e-5), ("entropy", 3e-4),
                          ("gamma", 0.995), ("lam", 0.95), ("ac-min-std", 0.1), ("ac-max-std", 1.0)]:
        p.add_argument("--" + name, type=float, default=default)
    p.add_argument("--grounder", choices=["constant", "msae"], default="msae")
    p.add_argument("--device", default="cpu")
    a = p.parse_args()
    if a.device != "cpu":
        torch.set_default_device(a.device)
    cuda = a.device.startswith("cuda")

    def now():
        if cuda:
            torch.cuda.synchronize()
        return time.perf_counter()

    a.obs = "state"
    torch.manual_seed(0)
    torch.set_num_threads(a.threads)
    B, T, Hz, A = a.batch, a.seq, a.horizon, a.action_dim
    wm = Rssm(a)
    grounder = Msae(a) if a.grounder == "msae" else None
    constant = nn.Parameter(torch.randn(a.grounding) * 0.1)
    wm_params = list(wm.parameters()) + ([*grounder.parameters()] if grounder else [constant])
    wm_opt = torch.optim.Adam(wm_params, lr=a.wm_lr, eps=1e-8)
    feat = a.deter + a.stoch
    actor, critic, slow = Mlp(feat, a.ac_hidden, 2 * A), Mlp(feat, a.ac_hidden, 1), Mlp(feat, a.ac_hidden, 1)
    slow.load_state_dict(critic.state_dict())
    actor_opt = torch.optim.Adam(actor.parameters(), lr=a.actor_lr, eps=1e-8)
    critic_opt = torch.optim.Adam(critic.parameters(), lr=a.critic_lr, eps=1e-8)
    norm = ReturnNorm()

    obs = torch.randn(B, T, a.state_dim)
    history = torch.randn(B, a.msae_window - 1, a.state_dim)
    actions = torch.rand(B, T, A) * 2 - 1
    rewards = torch.randn(B, T)
    is_first = torch.zeros(B, T)
    is_first[:, 0] = 1
    terminal = torch.zeros(B, T)
    times = {"wm": [], "imagine": [], "actor_critic": [], "total": []}

    for it in range(a.warmup + a.iters):
        t0 = now()
        # world model (+ grounder)
        wm_opt.zero_grad(set_to_none=True)
        if grounder:
            seq = torch.cat([history, obs], 1)  # [B, W-1+T, d_s]
            windows = seq.unfold(1, a.msae_window, 1).permute(0, 1, 3, 2).reshape(B * T, a.msae_window, -1)
            c, aux = grounder(windows)
            c = c.reshape(B, T, -1)
        else:
            c, aux = constant.expand(B, T, -1), torch.zeros(())
        total, _, _, _ = wm.loss(obs, actions, rewards, is_first, terminal, c)
        # loss() detaches c in its consistency terms; the gate reads it with gradient
        (total + aux).backward()
        torch.nn.utils.clip_grad_norm_(wm_params, 100.0)
        wm_opt.step()
        h, z = wm.last_states  # the posterior states of the batch, [B*T, ·]
        t1 = now()
        # imagination on the frozen world model
        for q in wm.parameters():
            q.requires_grad_(False)
        N = B * T
        feats, ents, pms, pss = [torch.cat([h, z], 1)], [], [], []
        for _ in range(Hz):
            out = actor(feats[-1])
            mean, std = out[:, :A], torch.sigmoid(out[:, A:] + 2) * (a.ac_max_std - a.ac_min_std) + a.ac_min_std
            eps = torch.randn_like(mean)
            u = mean + std * eps
            act = torch.tanh(u)
            log_pi = (-0.5 * eps.pow(2) - std.log() - 0.5 * math.log(2 * math.pi)
                      - (1 - act.pow(2) + 1e-6).log()).sum(1)
            ents.append(-log_pi)
            h = wm.gru_step(h, z, act)
            pm, ps = wm.members(h, wm.semantic(h))
            pick = torch.randint(a.ensemble, (N,))
            rows = torch.arange(N)
            z = pm[pick, rows] + ps[pick, rows] * torch.randn(N, a.stoch)
            pms.append(pm)
            pss.append(ps)
            feats.append(torch.cat([h, z], 1))
        feats = torch.stack(feats)  # [H+1, N, F]
        nxt = feats[1:].reshape(Hz * N, -1)
        rew = wm.reward(nxt).reshape(Hz, N)
        cont = torch.sigmoid(wm.cont(nxt)).reshape(Hz, N)
        if a.ensemble > 1 and a.intrinsic > 0:
            with torch.no_grad():
                bonus = eig_bhattacharyya(torch.stack(pms, 1), torch.stack(pss, 1))  # [H, N]
            rew = rew + a.intrinsic * bonus
        ents = torch.stack(ents)
        t2 = now()
        # actor-critic
        values = critic(feats).squeeze(-1)
        ret = lambda_returns(rew, cont, values, a.gamma, a.lam)
        disc = a.gamma * cont.detach()
        weights = torch.cumprod(torch.cat([torch.ones(1, N), disc[:-1]], 0), 0)
        scale = norm.update(ret)
        actor_loss = -((ret / scale + a.entropy * ents) * weights).mean()
        actor_opt.zero_grad(set_to_none=True)
        critic.zero_grad(set_to_none=True)
        actor_loss.backward()
        torch.nn.utils.clip_grad_norm_(actor.parameters(), 100.0)
        actor_opt.step()
        f = feats.detach()[:-1]
        v = critic(f, train=True).squeeze(-1)
        with torch.no_grad():
            s = slow(f).squeeze(-1)
        target = ret.detach()
        critic_loss = ((0.5 * (v - target).pow(2) + 0.5 * (v - s).pow(2)) * weights).mean()
        critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        torch.nn.utils.clip_grad_norm_(critic.parameters(), 100.0)
        critic_opt.step()
        with torch.no_grad():
            for ps_, pc in zip(slow.parameters(), critic.parameters()):
                ps_.mul_(0.98).add_(0.02 * pc)
        for q in wm.parameters():
            q.requires_grad_(True)
        _ = critic_loss.item()
        t3 = now()
        if it >= a.warmup:
            for k, v_ in zip(["wm", "imagine", "actor_critic", "total"],
                             [t1 - t0, t2 - t1, t3 - t2, t3 - t0]):
                times[k].append(v_ * 1e3)
    med = {k: sorted(v)[len(v) // 2] for k, v in times.items()}
    print(json.dumps({"ms": times, "median_ms": med, "grounder": a.grounder, "ensemble": a.ensemble,
                      "torch": torch.__version__, "threads": torch.get_num_threads(), "device": a.device}))


if __name__ == "__main__":
    main()
