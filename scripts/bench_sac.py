#!/usr/bin/env python3
"""The SAC update of `crates/agents/benches/sac_update.rs`, written in PyTorch, for a side-by-side
speed comparison (issue 4). Not used by any test.

Same work per update: batch 256, tanh-Gaussian policy 31-256-256 with mean and log-std heads of 6,
two Q nets 37-256-256-1 with Polyak targets, learned temperature, three Adam steps; the critic
target uses the policy on s' without gradient, the actor loss uses the critics from before the
critic step.

PyPI's `torch` brings its CUDA packages (about 4.7 GB), so install it into a throwaway
environment, never into the project's:

    python3 -m venv /tmp/torch-venv
    /tmp/torch-venv/bin/pip install torch            # or the CPU-only wheel index
    /tmp/torch-venv/bin/python scripts/bench_sac.py --threads 1
    /tmp/torch-venv/bin/python scripts/bench_sac.py --threads 2
"""

import argparse
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

OBS, ACT, BATCH, HIDDEN = 31, 6, 256, 256


def mlp(inp, out):
    return nn.Sequential(nn.Linear(inp, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, out))


class Policy(nn.Module):
    def __init__(self):
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(OBS, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, HIDDEN), nn.ReLU())
        self.mean = nn.Linear(HIDDEN, ACT)
        self.log_std = nn.Linear(HIDDEN, ACT)

    def sample(self, s):
        h = self.trunk(s)
        mu, log_std = self.mean(h), self.log_std(h).clamp(-20.0, 2.0)
        eps = torch.randn_like(mu)
        u = mu + log_std.exp() * eps
        # log N(u; mu, sigma) - sum log(1 - tanh(u)^2), the latter in its stable form.
        logp = (-0.5 * eps.pow(2) - log_std - 0.9189385).sum(1, keepdim=True)
        logp = logp - (2.0 * (0.6931472 - u - F.softplus(-2.0 * u))).sum(1, keepdim=True)
        return torch.tanh(u), logp


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--updates", type=int, default=300)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    pi, q1, q2 = Policy(), mlp(OBS + ACT, 1), mlp(OBS + ACT, 1)
    q1t, q2t = mlp(OBS + ACT, 1), mlp(OBS + ACT, 1)
    q1t.load_state_dict(q1.state_dict())
    q2t.load_state_dict(q2.state_dict())
    for p in list(q1t.parameters()) + list(q2t.parameters()):
        p.requires_grad_(False)
    log_alpha = torch.zeros(1, requires_grad=True)
    opt_pi = torch.optim.Adam(pi.parameters(), lr=3e-4)
    opt_q = torch.optim.Adam(list(q1.parameters()) + list(q2.parameters()), lr=3e-4)
    opt_a = torch.optim.Adam([log_alpha], lr=3e-4)
    n = 10_000
    data = [torch.randn(n, OBS), torch.randn(n, ACT), torch.randn(n, 1), torch.randn(n, OBS)]

    def update():
        idx = torch.randint(0, n, (BATCH,))
        s, a, r, s2 = (x[idx] for x in data)
        alpha = log_alpha.exp().detach()
        with torch.no_grad():
            a2, logp2 = pi.sample(s2)
            x2 = torch.cat([s2, a2], 1)
            y = r + 0.99 * (torch.min(q1t(x2), q2t(x2)) - alpha * logp2)
        x = torch.cat([s, a], 1)
        q_loss = F.mse_loss(q1(x), y) + F.mse_loss(q2(x), y)
        a_new, logp = pi.sample(s)
        xn = torch.cat([s, a_new], 1)
        pi_loss = (alpha * logp - torch.min(q1(xn), q2(xn))).mean()
        opt_pi.zero_grad()
        pi_loss.backward(inputs=list(pi.parameters()))
        opt_q.zero_grad()
        q_loss.backward()
        opt_pi.step()
        opt_q.step()
        a_loss = -(log_alpha * (logp.detach() - ACT)).mean()
        opt_a.zero_grad()
        a_loss.backward()
        opt_a.step()
        with torch.no_grad():
            for t, o in ((q1t, q1), (q2t, q2)):
                for pt, po in zip(t.parameters(), o.parameters()):
                    pt.mul_(0.995).add_(po, alpha=0.005)

    for _ in range(20):
        update()
    t0 = time.perf_counter()
    for _ in range(args.updates):
        update()
    dt = time.perf_counter() - t0
    print(f"torch {torch.__version__}, {args.threads} thread(s): {args.updates / dt:.1f} SAC updates/s")


if __name__ == "__main__":
    main()
