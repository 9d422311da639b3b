#!/usr/bin/env python3
"""The girl-rssm world model in PyTorch, for the speed comparison of `cargo bench -p girl-rssm`.

Same sizes, batch, losses and optimiser as the Rust model (girl-rssm/src): a Dreamer GRU
cell with gates in one matmul over [z, a, h]; posterior q(z | h, o) whose embedding half runs over
all B*T positions at once; K=5 gated prior heads as stacked weights and batched matmuls
(mu_k = mu0_k(h) + W_g,k sigmoid(W_c,k c + b_c,k)); CNN encoder 32/64/128 (4x4, stride 2, pad 1)
+ two-layer MLP and the mirrored transposed-CNN decoder, or state MLPs; reward, continue,
semantic (Psi on sg(h)) and projector (f_psi) heads; loss = recon + reward + continue + beta*Delta
+ mu*L_cm + semantic with Delta the mean member KL (balanced 0.8/0.2 between its dynamics and
representation halves, each floored at 1 free nat, as LossConfig::default), EIG (Bhattacharyya pairwise bound) and RPL
(variational bound) computed without gradient; global-norm clip 100; Adam lr 6e-4.

Prints one JSON line: {"ms_per_step": [...], "median_ms": ..., "torch": ..., "threads": ...}.
"""
import argparse
import json
import math
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class Mlp2(nn.Module):
    def __init__(self, i, h, o, act=F.elu):
        super().__init__()
        self.l1, self.l2, self.act = nn.Linear(i, h), nn.Linear(h, o), act

    def forward(self, x):
        return self.l2(self.act(self.l1(x)))


def std_from_raw(raw, min_std):
    return 2.0 * torch.sigmoid(raw / 2.0) + min_std


class Rssm(nn.Module):
    def __init__(self, a):
        super().__init__()
        self.a = a
        H, d, hid, K, dg = a.deter, a.stoch, a.hidden, a.ensemble, a.grounding
        feat = H + d
        self.pixels = a.obs == "pixels"
        if self.pixels:
            ch = [3, 32, 64, 128]
            self.convs = nn.ModuleList([nn.Conv2d(ch[i], ch[i + 1], 4, 2, 1) for i in range(3)])
            flat = 128 * (a.size // 8) ** 2
            self.enc_mlp = Mlp2(flat, hid, a.embed)
            self.dec_mlp = Mlp2(feat, hid, flat)
            self.dconvs = nn.ModuleList([nn.ConvTranspose2d(ch[3 - i], ch[2 - i], 4, 2, 1) for i in range(3)])
        else:
            self.enc_state = Mlp2(a.state_dim, hid, a.embed)
            self.dec_state = Mlp2(feat, hid, a.state_dim)
        self.gru = nn.Linear(d + a.action_dim + H, 3 * H)
        self.post_h = nn.Linear(H, hid)
        self.post_e = nn.Linear(a.embed, hid, bias=False)
        self.post_out = nn.Linear(hid, 2 * d)
        b2 = 1 / math.sqrt(hid)
        self.base1 = nn.Linear(H, K * hid)
        self.base2_w = nn.Parameter(torch.empty(K, hid, 2 * d).uniform_(-b2, b2))
        self.base2_b = nn.Parameter(torch.empty(K, 1, 2 * d).uniform_(-b2, b2))
        self.gate_c = nn.Linear(dg, K * dg)
        self.gate_g = nn.Parameter(torch.empty(K, dg, d).uniform_(-1 / math.sqrt(dg), 1 / math.sqrt(dg)))
        self.reward = Mlp2(feat, hid, 1)
        self.cont = Mlp2(feat, hid, 1)
        self.semantic = Mlp2(H, hid, dg)
        self.projector = Mlp2(d, a.proj_hidden, dg, act=F.relu)

    def embed(self, obs):
        B, T = obs.shape[:2]
        if self.pixels:
            y = obs.reshape(B * T, *obs.shape[2:]) - 0.5
            for c in self.convs:
                y = F.elu(c(y))
            return self.enc_mlp(y.reshape(B * T, -1))
        return self.enc_state(obs.reshape(B * T, -1))

    def decode(self, feat):
        if self.pixels:
            s = self.a.size // 8
            y = F.elu(self.dec_mlp(feat)).reshape(-1, 128, s, s)
            for i, c in enumerate(self.dconvs):
                y = c(y)
                if i < 2:
                    y = F.elu(y)
            return y
        return self.dec_state(feat)

    def gru_step(self, h, z, a):
        H = self.a.deter
        g = self.gru(torch.cat([z, a, h], 1))
        r = torch.sigmoid(g[:, :H])
        cand = torch.tanh(r * g[:, H:2 * H])
        u = torch.sigmoid(g[:, 2 * H:] - 1.0)
        return h + u * (cand - h)

    def members(self, h, c):
        a = self.a
        K, hid, d, dg = a.ensemble, a.hidden, a.stoch, a.grounding
        N = h.shape[0]
        hidden = F.elu(self.base1(h)).reshape(N, K, hid).transpose(0, 1)
        raw = torch.matmul(hidden, self.base2_w) + self.base2_b
        gate = torch.sigmoid(self.gate_c(c)).reshape(N, K, dg).transpose(0, 1)
        mean = raw[..., :d] + torch.matmul(gate, self.gate_g)
        return mean, std_from_raw(raw[..., d:], a.min_std)

    def loss(self, obs, actions, rewards, is_first, terminal, c, beta=1.0):
        a = self.a
        B, T = actions.shape[:2]
        N, d = B * T, a.stoch
        e_part = self.post_e(self.embed(obs)).reshape(B, T, -1)
        keep = (1.0 - is_first).unsqueeze(2)
        eps = torch.randn(B, T, d)
        h = torch.zeros(B, a.deter)
        z = torch.zeros(B, d)
        hs, means, stds, zs = [], [], [], []
        for t in range(T):
            k = keep[:, t]
            h = self.gru_step(h * k, z * k, actions[:, t] * k)
            raw = self.post_out(F.elu(self.post_h(h) + e_part[:, t]))
            mean, std = raw[:, :d], std_from_raw(raw[:, d:], a.min_std)
            z = mean + std * eps[:, t]
            hs.append(h); means.append(mean); stds.append(std); zs.append(z)
        h = torch.stack(hs, 1).reshape(N, -1)
        z = torch.stack(zs, 1).reshape(N, d)
        qm = torch.stack(means, 1).reshape(N, d)
        qs = torch.stack(stds, 1).reshape(N, d)
        feat = torch.cat([h, z], 1)
        self.last_states = (h.detach(), z.detach())  # imagination's start states (iteration_torch.py)
        if self.pixels:
            target = obs.reshape(N, *obs.shape[2:]) - 0.5
        else:
            target = obs.reshape(N, -1)
        recon = 0.5 * (self.decode(feat) - target).pow(2).reshape(N, -1).sum(1)
        reward = 0.5 * (self.reward(feat).squeeze(1) - rewards.reshape(N)).pow(2)
        logit = self.cont(feat).squeeze(1)
        y = 1.0 - terminal.reshape(N)
        cont = F.softplus(logit) - logit * y
        cc = c.reshape(N, -1)
        pm, ps = self.members(h, cc)  # [K, N, d]
        def kl_qp(qm, qs, pm, ps):  # KL(q || p_k), [K, N]
            return 0.5 * (2 * (ps.log() - qs.log()) + (qs.pow(2) + (qm - pm).pow(2)) / ps.pow(2) - 1).sum(-1)

        # KL balancing with free nats, as LossConfig::default (balance 0.8, free nats 1)
        dynamics = kl_qp(qm.detach(), qs.detach(), pm, ps).mean(0).clamp(min=a.free_nats)
        representation = kl_qp(qm, qs, pm.detach(), ps.detach()).mean(0).clamp(min=a.free_nats)
        drift = a.kl_balance * dynamics + (1.0 - a.kl_balance) * representation
        with torch.no_grad():
            kl = kl_qp(qm, qs, pm, ps)
            K = a.ensemble
            # EIG: Kolchinsky-Tracey pairwise excess with the Bhattacharyya distance
            mi, si = pm.unsqueeze(1), ps.unsqueeze(1)
            mj, sj = pm.unsqueeze(0), ps.unsqueeze(0)
            s = 0.5 * (si.pow(2) + sj.pow(2))
            db = ((mi - mj).pow(2) / (8 * s) + 0.5 * (s.log() - si.log() - sj.log())).sum(-1)  # [K, K, N]
            eig = -(torch.logsumexp(-db - math.log(K), 1)).mean(0)
            rpl = -(torch.logsumexp(-kl, 0) - math.log(K))
        cm = (self.projector(z) - cc.detach()).pow(2).sum(1)
        sem = (self.semantic(h.detach()) - cc.detach()).pow(2).sum(1)
        total = (recon + reward + cont + beta * drift + 0.1 * cm + sem).mean()
        return total, kl.mean(0).mean().item(), eig.mean().item(), rpl.mean().item()


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--obs", choices=["state", "pixels"], default="state")
    p.add_argument("--batch", type=int, default=50)
    p.add_argument("--seq", type=int, default=50)
    p.add_argument("--state-dim", type=int, default=39)
    p.add_argument("--action-dim", type=int, default=4)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--deter", type=int, default=512)
    p.add_argument("--stoch", type=int, default=32)
    p.add_argument("--hidden", type=int, default=512)
    p.add_argument("--embed", type=int, default=512)
    p.add_argument("--grounding", type=int, default=128)
    p.add_argument("--ensemble", type=int, default=5)
    p.add_argument("--proj-hidden", type=int, default=128)
    p.add_argument("--min-std", type=float, default=0.1)
    p.add_argument("--free-nats", type=float, default=1.0)
    p.add_argument("--kl-balance", type=float, default=0.8)
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    torch.manual_seed(0)
    torch.set_num_threads(a.threads)
    model = Rssm(a)
    opt = torch.optim.Adam(model.parameters(), lr=6e-4, eps=1e-8)
    B, T = a.batch, a.seq
    if a.obs == "pixels":
        obs = torch.rand(B, T, 3, a.size, a.size)
    else:
        obs = torch.randn(B, T, a.state_dim)
    actions = torch.rand(B, T, a.action_dim) * 2 - 1
    rewards = torch.randn(B, T)
    is_first = torch.zeros(B, T)
    is_first[:, 0] = 1
    terminal = torch.zeros(B, T)
    c = torch.randn(B, T, a.grounding)
    times = []
    for i in range(a.warmup + a.steps):
        t0 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        total, drift, eig, rpl = model.loss(obs, actions, rewards, is_first, terminal, c)
        total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 100.0)
        opt.step()
        loss_value = total.item()
        if i >= a.warmup:
            times.append((time.perf_counter() - t0) * 1e3)
    times_sorted = sorted(times)
    print(json.dumps({
        "obs": a.obs, "batch": B, "seq": T, "ms_per_step": times, "median_ms": times_sorted[len(times) // 2],
        "loss": loss_value, "drift": drift, "eig": eig, "rpl": rpl,
        "params": sum(x.numel() for x in model.parameters()),
        "torch": torch.__version__, "threads": torch.get_num_threads(),
    }))


if __name__ == "__main__":
    main()
