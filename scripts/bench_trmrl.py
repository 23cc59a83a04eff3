#!/usr/bin/env python3
"""One TRMRL gradient step in the authors' walker configuration, written in PyTorch, for a
side-by-side speed comparison with the Rust (burn) implementation (DESIGN.md section 4). Not used by
any test.

One gradient step = 5 planning SAC updates + 1 encoder/model step, all float32 on the CPU:

- sizes: walker obs 24, action 6, latent 15; meta-batch 16 tasks x batch 256 = 4096 rows; context
  batch 64 per task = 1024 rows of (s, a, r, s'), width 55.
- encoder 55-200-200-200-30 (ReLU): 15 factor means, 15 softplus variances (clamped at 1e-7); the
  posterior of a task is the normalized product of its 64 factors and the prior N(0, I).
- policy [s, z] 39-300-300-300 with mean and log-std heads of 6 (log-std clamped to [-20, 2]),
  tanh-Gaussian; twin Q [s, z, a] 45-300x3-1; V [s, z] 39-300x3-1 and its Polyak target (0.005);
  model: s' = s + T(s, a, z) with T 45-128x3-24, reward R 45-128x3-1.
- Adam 3e-4 (policy, Q, V, encoder), 1e-3 (model); alpha 1, reward scale 5, gamma 0.99.
- planning update: (s, a) from a pre-generated random pool, perturbed by N(0, 0.1^2), a clipped to
  [-1, 1], z ~ N(0, I) per row; y = 5 R(s,a,z) + 0.99 V_target(s + T(s,a,z), z) without gradient;
  Q loss, V loss against (min Q - log pi) of a fresh policy action, policy loss with 1e-3 mean and
  log-std regularizers; Adam steps on Q, V, policy (the policy gradient goes through the Q nets as
  they were before the Q step); Polyak update of V_target.
- encoder/model step: z from the posterior of each task's context (reparameterized), repeated to
  the task's 256 rows; loss = mean((5 r + 0.99 V_t(s', zbar) - 5 R(s,a,z) - 0.99 V_t(s_hat, zbar))^2)
  + 0.1 mean(KL), zbar = z without gradient, V_target frozen; one Adam step on encoder and model.

FLOP count (`flops()`): only matrix products, 2*m*n*k per forward product (bias adds, activations,
sampling, losses and Adam are left out; together they are well under 1% here). Per linear layer:
forward only (no-grad) x1; trained layer whose input also needs a gradient x3 (forward, weight
gradient, input gradient); trained first layer whose input needs no gradient x2 (forward, weight
gradient); frozen layer that a gradient passes through (Q nets in the policy loss, V_target at
s_hat) x2 (forward, input gradient). PyTorch skips the gradients it does not need, so the count
follows what it computes.

PyPI's `torch` brings its CUDA packages (about 4.7 GB), so install it into a throwaway
environment, never into the project's:

    python3 -m venv /tmp/torch-venv
    /tmp/torch-venv/bin/pip install torch --index-url https://download.pytorch.org/whl/cpu
    /tmp/torch-venv/bin/python scripts/bench_trmrl.py --threads 1
    /tmp/torch-venv/bin/python scripts/bench_trmrl.py --threads 2 --json
"""

import argparse
import json
import os
import statistics
import time

OBS, ACT, LATENT = 24, 6, 15
TASKS, BATCH, CONTEXT = 16, 256, 64
ROWS, CROWS = TASKS * BATCH, TASKS * CONTEXT
CTX_W = 2 * OBS + ACT + 1
ENC_H, RL_H, MODEL_H = 200, 300, 128
PLANNING_STEPS = 5
REWARD_SCALE, GAMMA, TAU, KL_LAMBDA, ALPHA = 5.0, 0.99, 0.005, 0.1, 1.0
POOL = 10_000  # transitions per task in the pre-generated random pool


def mlp_flops(rows, dims, mode, input_grad=False):
    """FLOPs of the matrix products of an MLP with layer widths `dims` on `rows` rows.

    mode: "fwd" (no gradient), "train" (weight gradients; input gradient too where `input_grad`
    or past the first layer) or "through" (frozen weights, gradient to the input)."""
    total = 0
    for i, (k, n) in enumerate(zip(dims[:-1], dims[1:])):
        f = 2 * rows * k * n
        if mode == "fwd":
            mult = 1
        elif mode == "train":
            mult = 3 if (i > 0 or input_grad) else 2
        else:
            mult = 2
        total += mult * f
    return total


def flops():
    """FLOPs of one gradient step; returns (total, planning update, encoder/model step)."""
    pol = [OBS + LATENT, RL_H, RL_H, RL_H, 2 * ACT]  # the two heads as one 300 x 12 product
    q = [OBS + LATENT + ACT, RL_H, RL_H, RL_H, 1]
    v = [OBS + LATENT, RL_H, RL_H, RL_H, 1]
    trans = [OBS + ACT + LATENT, MODEL_H, MODEL_H, MODEL_H, OBS]
    rew = [OBS + ACT + LATENT, MODEL_H, MODEL_H, MODEL_H, 1]
    enc = [CTX_W, ENC_H, ENC_H, ENC_H, 2 * LATENT]
    plan = (
        mlp_flops(ROWS, trans, "fwd") + mlp_flops(ROWS, rew, "fwd")  # model, no grad
        + mlp_flops(ROWS, v, "fwd")  # V_target(s_hat, z)
        + 2 * mlp_flops(ROWS, q, "train")  # Q1, Q2 on the data actions
        + mlp_flops(ROWS, pol, "train")  # policy
        + 2 * mlp_flops(ROWS, q, "through")  # Q1, Q2 on the policy's actions
        + mlp_flops(ROWS, v, "train")  # V
    )
    encm = (
        mlp_flops(CROWS, enc, "train")  # encoder on the context
        + mlp_flops(ROWS, trans, "train", input_grad=True)  # z needs a gradient
        + mlp_flops(ROWS, rew, "train", input_grad=True)
        + mlp_flops(ROWS, v, "fwd")  # V_target(s', zbar)
        + mlp_flops(ROWS, v, "through")  # V_target(s_hat, zbar)
    )
    return PLANNING_STEPS * plan + encm, plan, encm


def loadavg():
    try:
        with open("/proc/loadavg") as f:
            return " ".join(f.read().split()[:3])
    except OSError:
        return "n/a"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--steps", type=int, default=10, help="timed gradient steps")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a line")
    args = ap.parse_args()
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # before torch loads its thread pools
        os.environ[var] = str(args.threads)

    import torch
    import torch.nn as nn
    import torch.nn.functional as F

    torch.set_num_threads(args.threads)
    torch.set_num_interop_threads(1)
    torch.manual_seed(0)

    def mlp(inp, hidden, out):
        layers, w = [], inp
        for _ in range(3):
            layers += [nn.Linear(w, hidden), nn.ReLU()]
            w = hidden
        return nn.Sequential(*layers, nn.Linear(w, out))

    class Policy(nn.Module):
        def __init__(self):
            super().__init__()
            self.trunk = mlp(OBS + LATENT, RL_H, RL_H)[:-1]  # three hidden layers with ReLU
            self.mean = nn.Linear(RL_H, ACT)
            self.log_std = nn.Linear(RL_H, ACT)

        def forward(self, x):
            h = self.trunk(x)
            mu, log_std = self.mean(h), self.log_std(h).clamp(-20.0, 2.0)
            eps = torch.randn_like(mu)
            u = mu + log_std.exp() * eps
            # log N(u; mu, sigma) - sum log(1 - tanh(u)^2), the latter in its stable form.
            logp = (-0.5 * eps.pow(2) - log_std - 0.9189385).sum(1, keepdim=True)
            logp = logp - (2.0 * (0.6931472 - u - F.softplus(-2.0 * u))).sum(1, keepdim=True)
            return torch.tanh(u), logp, mu, log_std

    class Model(nn.Module):
        def __init__(self):
            super().__init__()
            self.trans = mlp(OBS + ACT + LATENT, MODEL_H, OBS)
            self.rew = mlp(OBS + ACT + LATENT, MODEL_H, 1)

        def forward(self, s, a, z):
            x = torch.cat([s, a, z], 1)
            return self.rew(x), s + self.trans(x)

    encoder = mlp(CTX_W, ENC_H, 2 * LATENT)
    policy = Policy()
    q1, q2 = mlp(OBS + LATENT + ACT, RL_H, 1), mlp(OBS + LATENT + ACT, RL_H, 1)
    v = mlp(OBS + LATENT, RL_H, 1)
    v_target = mlp(OBS + LATENT, RL_H, 1)
    v_target.load_state_dict(v.state_dict())
    for p in v_target.parameters():
        p.requires_grad_(False)
    model = Model()
    q_params = list(q1.parameters()) + list(q2.parameters())
    pi_params = list(policy.parameters())
    opt_pi = torch.optim.Adam(pi_params, lr=3e-4)
    opt_q = torch.optim.Adam(q_params, lr=3e-4)
    opt_v = torch.optim.Adam(v.parameters(), lr=3e-4)
    opt_enc = torch.optim.Adam(encoder.parameters(), lr=3e-4)
    opt_model = torch.optim.Adam(model.parameters(), lr=1e-3)

    # Pre-generated random per-task replay pools: s, a (in [-1, 1]), r, s'.
    pool_s = torch.randn(TASKS, POOL, OBS)
    pool_a = torch.rand(TASKS, POOL, ACT) * 2 - 1
    pool_r = torch.randn(TASKS, POOL, 1)
    pool_s2 = pool_s + 0.1 * torch.randn(TASKS, POOL, OBS)
    task_ix = torch.arange(TASKS).unsqueeze(1)

    def sample(rows_per_task):
        idx = torch.randint(0, POOL, (TASKS, rows_per_task))
        return tuple(x[task_ix, idx].reshape(TASKS * rows_per_task, -1) for x in (pool_s, pool_a, pool_r, pool_s2))

    def planning_update():
        s, a, _, _ = sample(BATCH)
        s = s + 0.1 * torch.randn_like(s)
        a = (a + 0.1 * torch.randn_like(a)).clamp(-1.0, 1.0)
        z = torch.randn(ROWS, LATENT)
        with torch.no_grad():
            r_hat, s_hat = model(s, a, z)
            y = REWARD_SCALE * r_hat + GAMMA * v_target(torch.cat([s_hat, z], 1))
        sz = torch.cat([s, z], 1)
        x = torch.cat([sz, a], 1)
        q_loss = F.mse_loss(q1(x), y) + F.mse_loss(q2(x), y)
        a_new, logp, mu, log_std = policy(sz)
        xn = torch.cat([sz, a_new], 1)
        min_q = torch.min(q1(xn), q2(xn))
        v_loss = F.mse_loss(v(sz), (min_q - ALPHA * logp).detach())
        pi_loss = (ALPHA * logp - min_q).mean() + 1e-3 * mu.pow(2).mean() + 1e-3 * log_std.pow(2).mean()
        opt_pi.zero_grad()
        pi_loss.backward(inputs=pi_params)  # no Q weight gradients from the policy loss
        opt_q.zero_grad()
        q_loss.backward()
        opt_v.zero_grad()
        v_loss.backward()
        opt_q.step()
        opt_v.step()
        opt_pi.step()
        with torch.no_grad():
            for pt, po in zip(v_target.parameters(), v.parameters()):
                pt.mul_(1.0 - TAU).add_(po, alpha=TAU)

    def encoder_model_step():
        cs, ca, cr, cs2 = sample(CONTEXT)
        out = encoder(torch.cat([cs, ca, cr, cs2], 1)).view(TASKS, CONTEXT, 2 * LATENT)
        mu_k = out[..., :LATENT]
        var_k = F.softplus(out[..., LATENT:]).clamp_min(1e-7)
        prec = 1.0 + (1.0 / var_k).sum(1)  # the prior N(0, I) is one more factor
        mean = (mu_k / var_k).sum(1) / prec
        var = 1.0 / prec
        kl = 0.5 * (var + mean.pow(2) - 1.0 - var.log()).sum(1)  # KL(q || N(0, I)) per task
        z = mean + var.sqrt() * torch.randn_like(mean)
        z = z.repeat_interleave(BATCH, 0)
        s, a, r, s2 = sample(BATCH)
        r_hat, s_hat = model(s, a, z)
        zbar = z.detach()
        with torch.no_grad():
            target = REWARD_SCALE * r + GAMMA * v_target(torch.cat([s2, zbar], 1))
        pred = REWARD_SCALE * r_hat + GAMMA * v_target(torch.cat([s_hat, zbar], 1))
        loss = (target - pred).pow(2).mean() + KL_LAMBDA * kl.mean()
        opt_enc.zero_grad()
        opt_model.zero_grad()
        loss.backward()
        opt_enc.step()
        opt_model.step()

    def gradient_step():
        for _ in range(PLANNING_STEPS):
            planning_update()
        encoder_model_step()

    load_before = loadavg()
    for _ in range(args.warmup):
        gradient_step()
    times = []
    for _ in range(args.steps):
        t0 = time.perf_counter()
        gradient_step()
        times.append(time.perf_counter() - t0)
    load_after = loadavg()
    total, plan, encm = flops()
    med, best = statistics.median(times), min(times)
    res = {
        "torch": torch.__version__,
        "threads": args.threads,
        "warmup": args.warmup,
        "steps": args.steps,
        "ms_per_step_median": round(1e3 * med, 2),
        "ms_per_step_min": round(1e3 * best, 2),
        "gflop_per_step": round(total / 1e9, 3),
        "gflop_planning_update": round(plan / 1e9, 3),
        "gflop_encoder_model_step": round(encm / 1e9, 3),
        "gflops_at_median": round(total / 1e9 / med, 2),
        "gflops_at_min": round(total / 1e9 / best, 2),
        "loadavg_before": load_before,
        "loadavg_after": load_after,
    }
    if args.json:
        print(json.dumps(res))
    else:
        print(
            f"torch {res['torch']}, {args.threads} thread(s): TRMRL gradient step median "
            f"{res['ms_per_step_median']:.1f} ms, min {res['ms_per_step_min']:.1f} ms "
            f"({args.steps} timed after {args.warmup} warm-up), {res['gflop_per_step']:.1f} GFLOP, "
            f"{res['gflops_at_median']:.1f} GFLOP/s at the median; loadavg {load_before} -> {load_after}"
        )


if __name__ == "__main__":
    main()
