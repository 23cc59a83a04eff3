#!/usr/bin/env python3
"""SciPy / slycot side of the LQR solver benchmark, next to `trmrl lqr bench`.

Same problem distribution as the Rust side (n = m, a_ij ~ U[0, 0.3*20/n]
rescaled to rho(A) = 1.5, b_ij ~ U[0, 0.1], Q = R = I, g = 0.9), one BLAS
thread, median wall time over `--reps` problems:

* scipy.linalg.solve_discrete_are on (sqrt(g) A, sqrt(g) B)  (Schur/QZ)
* slycot.sb02od, the SLICOT routine behind it in MATLAB/python-control
* scipy.linalg.solve_discrete_lyapunov on sqrt(g) * 0.9/rho * A'  (bilinear/direct)

Usage: python3 scripts/bench_lqr.py [--trmrl target/release/trmrl] [--n 20,50,100,200]
(needs numpy, scipy, threadpoolctl; slycot optional). With --trmrl it also runs
`trmrl lqr bench --json` and prints both in one table.
"""
import argparse
import json
import subprocess
import time

import numpy as np
import scipy.linalg as sla
from threadpoolctl import threadpool_limits

try:
    import slycot
except ImportError:  # optional
    slycot = None


def problem(rng, n, gamma):
    a = rng.uniform(0.0, 0.3 * 20.0 / n, (n, n))
    a *= 1.5 / max(abs(np.linalg.eigvals(a)))
    b = rng.uniform(0.0, 0.1, (n, n))
    return a, b, np.eye(n), np.eye(n), gamma


def residual(a, b, q, r, g, p):
    bp = b.T @ p
    k = np.linalg.solve(r + g * bp @ b, g * bp @ a)
    res = q + g * a.T @ p @ a - g * a.T @ p @ b @ k - p
    return np.linalg.norm(res) / np.linalg.norm(p)


def median_ms(f, reps):
    times = []
    out = None
    for i in range(reps):
        t = time.perf_counter()
        out = f(i)
        times.append((time.perf_counter() - t) * 1e3)
    return float(np.median(times)), out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", default="20,50,100,200")
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--gamma", type=float, default=0.9)
    ap.add_argument("--trmrl", default=None)
    args = ap.parse_args()
    ns = [int(x) for x in args.n.split(",")]
    rust = {}
    if args.trmrl:
        out = subprocess.run(
            [args.trmrl, "lqr", "bench", "--json", "--n", args.n, "--reps", str(args.reps), "--gamma", str(args.gamma)],
            check=True, capture_output=True, text=True, env={"RAYON_NUM_THREADS": "1"},
        ).stdout
        for line in out.splitlines():
            row = json.loads(line)
            rust[row["n"]] = row
    print("| n | trmrl SDA ms | trmrl Newton warm ms | SciPy DARE ms | slycot SB02OD ms | trmrl Lyapunov ms | SciPy Lyapunov ms | max residual trmrl / SciPy |")
    print("|---:|---:|---:|---:|---:|---:|---:|---|")
    with threadpool_limits(limits=1):
        for n in ns:
            rng = np.random.default_rng(7)
            probs = [problem(rng, n, args.gamma) for _ in range(args.reps)]
            s = np.sqrt(args.gamma)

            def scipy_dare(i):
                a, b, q, r, g = probs[i]
                return sla.solve_discrete_are(s * a, s * b, q, r)

            t_dare, _ = median_ms(scipy_dare, args.reps)
            res = max(residual(*probs[i], scipy_dare(i)) for i in range(args.reps))
            t_sly = float("nan")
            if slycot is not None:
                def sly(i):
                    a, b, q, r, g = probs[i]
                    return slycot.sb02od(n, n, s * a, s * b, q, r, "D")[0]
                t_sly, _ = median_ms(sly, args.reps)

            def scipy_lyap(i):
                a, _, q, _, g = probs[i]
                rho = max(abs(np.linalg.eigvals(a)))
                return sla.solve_discrete_lyapunov(s * 0.9 / rho * a.T, q)

            t_lyap, _ = median_ms(scipy_lyap, args.reps)
            r = rust.get(n, {})
            fmt = lambda v: f"{v:.3f}" if isinstance(v, float) and v == v else "-"
            print(
                f"| {n} | {fmt(r.get('dare_sda_ms'))} | {fmt(r.get('dare_warm_ms'))} | {t_dare:.3f} | {fmt(t_sly)} | "
                f"{fmt(r.get('lyapunov_ms'))} | {t_lyap:.3f} | {r.get('residual_max', float('nan')):.1e} / {res:.1e} |"
            )
        hard_case(args.trmrl)


def hard_case(trmrl):
    """A nearly unstabilizable problem: the unstable mode (1.5) of A is reached by B
    only through a row scaled by 1e-6. Residuals of both solutions computed here,
    the same way, in float64."""
    import os
    import tempfile

    rng = np.random.default_rng(3)
    n, m, g = 6, 2, 0.9
    a = np.diag([1.5, 0.5, 0.3, 0.2, 0.1, 0.05]) + 0.01 * rng.standard_normal((n, n))
    b = rng.uniform(0.5, 1.0, (n, m))
    b[0, :] *= 1e-6
    a[0, 1:] = 0.0  # nothing but that row of B reaches the unstable state
    q, r = np.eye(n), np.eye(m)
    s = np.sqrt(g)
    rows = []
    p_sp = sla.solve_discrete_are(s * a, s * b, q, r)
    rows.append(("SciPy solve_discrete_are", residual(a, b, q, r, g, p_sp), np.linalg.norm(p_sp, 2)))
    if slycot is not None:
        p_sl = slycot.sb02od(n, m, s * a, s * b, q, r, "D")[0]
        rows.append(("SLICOT SB02OD", residual(a, b, q, r, g, p_sl), np.linalg.norm(p_sl, 2)))
    if trmrl:
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "p.json")
            with open(path, "w") as f:
                json.dump({"a": a.tolist(), "b": b.tolist(), "q": q.tolist(), "r": r.tolist(), "gamma": g}, f)
            out = subprocess.run([trmrl, "lqr", "dare", "--input", path], capture_output=True, text=True)
        if out.returncode == 0:
            p_rs = np.array(json.loads(out.stdout)["p"])
            rows.append(("trmrl lqr dare (doubling)", residual(a, b, q, r, g, p_rs), np.linalg.norm(p_rs, 2)))
        else:
            rows.append(("trmrl lqr dare (doubling): " + out.stderr.strip(), float("nan"), float("nan")))
    print()
    print("Nearly unstabilizable problem (n = 6, m = 2, unstable mode reached through a 1e-6 row):")
    print()
    print("| solver | relative residual | norm of P |")
    print("|---|---:|---:|")
    for name, res, norm in rows:
        print(f"| {name} | {res:.1e} | {norm:.3e} |")


if __name__ == "__main__":
    main()
