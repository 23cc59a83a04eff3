#!/usr/bin/env python3
"""The PPO shapes of `crates/agents/benches/ppo_update.rs`, written in PyTorch, for a side-by-side
speed comparison (issue 13). Not used by any test.

* rl2: a GRU of 128 units on 32 recurrent inputs (walker obs 24, previous action 6, reward,
  done), policy and value heads of one tanh layer of 128 on the GRU's state, a state-independent
  log-std of 6; 16 environments x a 600-step trial per update, 2 epochs of 1 minibatch (16 whole
  sequences through the GRU, the trial's one reset at its first step, as the reference code's
  masked GRU runs it: one `nn.GRU` call per segment between resets).
* rl2-ref: RL^2's preset policy since session 11: the same with ReLU embeddings of the state,
  previous action and previous reward (32, 16, 16; the done flag as it is) before the GRU, and
  a 128-unit ReLU layer between the GRU and the heads (the reference code's RL^2 encoder).
* ppo: VariBAD's policy, feed-forward, two tanh layers of 128 on 44 inputs (obs 24 and the belief's
  mean and log-variance of 10 each), separate value net of the same shape; 16 x 200 steps, 2 epochs
  of 2 minibatches.

Each shape times `act` (one acting step for 16 environments, no gradient) and `update` (one PPO
update: clipped surrogate, clipped Huber value loss, entropy bonus, global gradient-norm clip 0.5,
Adam 7e-4). Install torch into a throwaway environment (see scripts/bench_sac.py), then:

    /tmp/torch-venv/bin/python scripts/bench_ppo.py --threads 1
    /tmp/torch-venv/bin/python scripts/bench_ppo.py --threads 2
"""

import argparse
import math
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

OBS, ACT, ENVS = 24, 6, 16
REC = OBS + ACT + 2
CLIP, VALUE_COEF, ENTROPY_COEF, MAX_NORM, LR = 0.05, 0.5, 0.01, 0.5, 7e-4


def mlp(inp, hidden, out):
    layers, w = [], inp
    for h in hidden:
        layers += [nn.Linear(w, h), nn.Tanh()]
        w = h
    return nn.Sequential(*layers, nn.Linear(w, out))


class Embedding(nn.Module):
    """[s, a, r, d] -> [relu(s W_s), relu(a W_a), relu(r W_r), d]"""

    def __init__(self):
        super().__init__()
        self.s, self.a, self.r = nn.Linear(OBS, 32), nn.Linear(ACT, 16), nn.Linear(1, 16)

    def forward(self, rec):
        s, a, r, d = rec.split([OBS, ACT, 1, 1], dim=-1)
        return torch.cat([F.relu(self.s(s)), F.relu(self.a(a)), F.relu(self.r(r)), d], dim=-1)


class ActorCritic(nn.Module):
    def __init__(self, inp, hidden, gru, embedded=False):
        super().__init__()
        self.embed = Embedding() if embedded else None
        rec_width = 32 + 16 + 16 + 1 if embedded else REC
        self.gru = nn.GRU(rec_width, gru, batch_first=True) if gru else None
        self.latent = nn.Linear(gru, 128) if embedded else None
        width = 128 if embedded else (gru if gru else inp)
        self.actor = mlp(width, hidden, ACT)
        self.critic = mlp(width, hidden, 1)
        self.log_std = nn.Parameter(torch.zeros(ACT))

    def features(self, h):
        return F.relu(self.latent(h)) if self.latent is not None else h

    def step(self, x, rec, h):
        if self.gru is not None:
            if self.embed is not None:
                rec = self.embed(rec)
            out, h = self.gru(rec.unsqueeze(1), h.unsqueeze(0))
            f, h = self.features(out.squeeze(1)), h.squeeze(0)
        else:
            f = x
        return self.actor(f), self.critic(f), h

    def sequences(self, x, rec, h0):
        """x [b, t, in], rec [b, t, rec], h0 [b, H] -> means, values [b t, .]"""
        b, t, _ = x.shape
        if self.gru is not None:
            if self.embed is not None:
                rec = self.embed(rec)
            out, _ = self.gru(rec, h0.unsqueeze(0))
            f = self.features(out.reshape(b * t, -1))
        else:
            f = x.reshape(b * t, -1)
        return self.actor(f), self.critic(f)


def log_prob(a, mean, log_std):
    return (-0.5 * ((a - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1, keepdim=True)


def huber(x):
    return F.smooth_l1_loss(x, torch.zeros_like(x), reduction="none")


def timed(warm, reps, f):
    times = []
    for i in range(warm + reps):
        t0 = time.perf_counter()
        f()
        if i >= warm:
            times.append(time.perf_counter() - t0)
    times.sort()
    return times[len(times) // 2], times[0]


def bench(name, inp, hidden, gru, steps, minibatches, epochs=2, embedded=False):
    torch.manual_seed(0)
    net = ActorCritic(inp, hidden, gru, embedded)
    opt = torch.optim.Adam(net.parameters(), lr=LR)
    x1, r1 = torch.randn(ENVS, inp), torch.randn(ENVS, REC)
    h1 = torch.zeros(ENVS, max(gru, 1))

    def act():
        with torch.no_grad():
            mean, value, _ = net.step(x1, r1, h1)
            a = mean + net.log_std.exp() * torch.randn_like(mean)
            log_prob(a, mean, net.log_std)
            a.numpy()

    t_act, t_act_min = timed(20, 200, act)

    # A rollout filled by the policy itself, so the ratios start at 1.
    n = ENVS * steps
    x = torch.randn(ENVS, steps, inp)
    rec = torch.randn(ENVS, steps, REC)
    h0 = torch.zeros(ENVS, max(gru, 1))
    with torch.no_grad():
        mean, old_values = net.sequences(x, rec, h0)
        actions = mean + net.log_std.exp() * torch.randn_like(mean)
        old_log_probs = log_prob(actions, mean, net.log_std)
    advantages = torch.randn(n, 1)
    returns = old_values + advantages
    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-5)

    def update():
        units = ENVS if gru else n
        per = -(-units // minibatches)
        for _ in range(epochs):
            order = torch.randperm(units)
            for k in range(0, units, per):
                chunk = order[k : k + per]
                if gru:
                    rows = (chunk.unsqueeze(1) * steps + torch.arange(steps)).reshape(-1)
                    mean, value = net.sequences(x[chunk], rec[chunk], h0[chunk])
                else:
                    rows = chunk
                    mean, value = net.sequences(x.reshape(n, 1, inp)[chunk], None, None)
                lp = log_prob(actions[rows], mean, net.log_std)
                ratio = (lp - old_log_probs[rows]).exp()
                adv = advantages[rows]
                policy_loss = -torch.min(ratio * adv, ratio.clamp(1 - CLIP, 1 + CLIP) * adv).mean()
                ret, old_v = returns[rows], old_values[rows]
                clipped = old_v + (value - old_v).clamp(-CLIP, CLIP)
                value_loss = 0.5 * torch.max(huber(value - ret), huber(clipped - ret)).mean()
                entropy = (net.log_std + 0.5 + 0.5 * math.log(2 * math.pi)).sum()
                loss = policy_loss + VALUE_COEF * value_loss - ENTROPY_COEF * entropy
                opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(net.parameters(), MAX_NORM)
                opt.step()

    t_upd, t_upd_min = timed(1, 5, update)
    print(
        f"{name} act [{ENVS} envs]: median {t_act * 1e3:.3f} ms (min {t_act_min * 1e3:.3f}) -> "
        f"{ENVS / t_act:.0f} control steps/s of acting"
    )
    print(
        f"{name} update [{ENVS} x {steps} steps, {epochs} epochs x {minibatches} minibatches]: "
        f"median {t_upd * 1e3:.1f} ms (min {t_upd_min * 1e3:.1f}) -> {n / t_upd:.0f} samples/s of updating"
    )


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} thread(s)")
    bench("rl2", OBS, [128], 128, 600, 1)
    bench("rl2-ref", OBS, [128], 128, 600, 1, embedded=True)
    bench("ppo", OBS + 20, [128, 128], 0, 200, 2)


if __name__ == "__main__":
    main()
