"""Speed of the Python package (issue 14), printed as Markdown tables for the README.

    scripts/setup-python.sh && .deps/py/bin/python python/bench.py [--quick]

1. Walker control steps per second seen from Python (random actions drawn beforehand, 10
   MuJoCo steps per control step, episodes of 200 steps with autoreset):
   * ``TrmrlVectorEnv`` with 1, 8 and 32 tasks on 1 and 2 threads;
   * Gymnasium's ``SyncVectorEnv`` and ``AsyncVectorEnv`` over our single ``TrmrlEnv``;
   * the same MJCF stepped by the ``mujoco`` Python bindings in a Python loop over the
     tasks (the observation read each step, as an environment written in Python would);
   * the Rust-only rate: ``VecEnv.random_rollout``, the same stepping with no Python per
     step.
2. ``trmrl.lqr.solve_dare`` against ``scipy.linalg.solve_discrete_are`` at n = 20, 50, 100,
   200 (m = n / 4, gamma = 1, call overhead included): median of repeated calls.

Only numbers from one run compare: the processor changes between sessions.
"""

from __future__ import annotations

import argparse
import os
import time

import mujoco
import numpy as np
import scipy.linalg
from gymnasium.vector import AsyncVectorEnv, SyncVectorEnv

from trmrl import envs, lqr


def timed(fn, repeats):
    """The best of ``repeats`` timings: the virtual machines here lose 10-30% at random
    moments, and the fastest run is the one least disturbed."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def vector_rate(vec, n, steps, repeats):
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (steps, n, 6)).astype(np.float32)
    vec.reset(seed=0)

    def run():
        for a in acts:
            vec.step(a)

    return n * steps / timed(run, repeats)


def mujoco_loop_rate(fam, tasks, steps, repeats):
    models = [mujoco.MjModel.from_xml_string(fam.mjcf(t)) for t in tasks]
    datas = [mujoco.MjData(m) for m in models]
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (steps, len(tasks), 6))

    def reset(m, d):
        mujoco.mj_resetData(m, d)
        d.qpos[2] = rng.uniform(-np.pi, np.pi)
        d.qpos[3:] = rng.uniform(m.jnt_range[3:, 0], m.jnt_range[3:, 1])
        mujoco.mj_forward(m, d)

    def run():
        for m, d in zip(models, datas):
            reset(m, d)
        for t, a in enumerate(acts):
            for i, (m, d) in enumerate(zip(models, datas)):
                if t % 200 == 199:
                    reset(m, d)
                    continue
                d.ctrl[:] = a[i]
                mujoco.mj_step(m, d, nstep=10)
                _ = np.concatenate(
                    (d.xmat[1:, [0, 2]].ravel(), [d.xpos[1, 2]], d.qvel)
                ).astype(np.float32)

    return len(tasks) * steps / timed(run, repeats)


def walker_table(quick):
    fam = envs.WalkerFamily(seed=0, n_train=32, n_test=1)
    steps = 200 if quick else 1000
    reps = 1 if quick else 5
    rows = []
    for n in (1, 8, 32):
        tasks = fam.train_tasks[:n]
        s = max(steps // n * 4, 100) if n > 1 else steps * 2
        for threads in (1, 2):
            vec = envs.TrmrlVectorEnv(fam, tasks, threads=threads)
            rows.append((f"TrmrlVectorEnv, {n} tasks, {threads} thread{'s' * (threads > 1)}",
                         vector_rate(vec, n, s, reps)))
            episodes = max(1, n * s // 200 // n)

            def rust():
                vec.random_rollout(episodes, seed=1)

            rows.append((f"Rust only (random_rollout), {n} tasks, {threads} thread{'s' * (threads > 1)}",
                         n * episodes * 200 / timed(rust, reps)))
        sync = SyncVectorEnv([lambda t=t: envs.TrmrlEnv(fam, t) for t in tasks])
        rows.append((f"SyncVectorEnv of TrmrlEnv, {n} tasks", vector_rate(sync, n, s, reps)))
        sync.close()
        if n > 1:
            asyn = AsyncVectorEnv([lambda t=t: envs.TrmrlEnv(fam, t) for t in tasks])
            rows.append((f"AsyncVectorEnv of TrmrlEnv, {n} tasks ({n} processes)",
                         vector_rate(asyn, n, s // 2, reps)))
            asyn.close()
        rows.append((f"mujoco Python bindings, Python loop, {n} tasks",
                     mujoco_loop_rate(fam, tasks, s // 2, reps)))
    print(f"| walker stepping (mujoco {mujoco.__version__}, {os.cpu_count()} cores) | control steps/s |")
    print("| --- | ---: |")
    for name, rate in rows:
        print(f"| {name} | {rate:,.0f} |")


def lqr_table(quick):
    print()
    print("| n (m = n/4) | trmrl.lqr.solve_dare | scipy solve_discrete_are | speed-up |")
    print("| ---: | ---: | ---: | ---: |")
    for n in (20, 50, 100, 200):
        m = max(1, n // 4)
        rng = np.random.default_rng(n)
        a = rng.normal(size=(n, n)) / np.sqrt(n) * 1.1
        b = rng.normal(size=(n, m))
        q, r = np.eye(n), np.eye(m)
        reps = 3 if quick else (20 if n <= 100 else 5)
        ours = timed(lambda: lqr.solve_dare(a, b, q, r), reps)
        theirs = timed(lambda: scipy.linalg.solve_discrete_are(a, b, q, r), reps)
        p1, _, _ = lqr.solve_dare(a, b, q, r)
        p2 = scipy.linalg.solve_discrete_are(a, b, q, r)
        rel = np.abs(p1 - p2).max() / np.abs(p2).max()
        assert rel < 1e-6, f"solutions differ at n={n}: {rel:.1e}"
        print(f"| {n} | {ours * 1e3:.2f} ms | {theirs * 1e3:.2f} ms | {theirs / ours:.2f}x |")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps and repeats (a smoke run)")
    ap.add_argument("--only", choices=["walker", "lqr"], help="one table only")
    args = ap.parse_args()
    if args.only in (None, "walker"):
        walker_table(args.quick)
    if args.only in (None, "lqr"):
        lqr_table(args.quick)


if __name__ == "__main__":
    main()
