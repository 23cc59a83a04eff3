#!/usr/bin/env python3
"""Reference solutions from SciPy for the LQR crate's tests.

Writes crates/lqr/tests/fixtures/scipy.json: discounted DARE problems solved by
scipy.linalg.solve_discrete_are (Schur/QZ method, the SLICOT SB02OD family) on
the scaled pair (sqrt(g) A, sqrt(g) B), and discounted Lyapunov problems
P = W + g A'PA solved by scipy.linalg.solve_discrete_lyapunov.

Usage: python3 scripts/lqr_fixtures.py   (needs numpy and scipy; the committed
file was made with the versions recorded in it)
"""
import json
import os

import numpy as np
import scipy
import scipy.linalg as sla


def problem(rng, n, m, rho, gamma, cond=None):
    a = rng.uniform(0.0, 0.3, (n, n))
    a *= rho / max(abs(np.linalg.eigvals(a)))
    b = rng.uniform(0.0, 0.1, (n, m))
    q = np.eye(n)
    r = np.eye(m)
    if cond is not None:
        # Badly scaled costs: Q and R with eigenvalues spread over `cond`.
        u, _ = np.linalg.qr(rng.standard_normal((n, n)))
        q = u @ np.diag(np.logspace(0, np.log10(cond), n)) @ u.T
        q = (q + q.T) / 2
        r = np.diag(np.logspace(0, -np.log10(cond) / 2, m))
    return a, b, q, r, gamma


def main():
    rng = np.random.default_rng(20261213)
    dare = []
    for n, m, rho, gamma, cond in [
        (1, 1, 2.0, 0.9, None),
        (3, 2, 1.5, 1.0, None),
        (8, 3, 3.0, 0.9, None),
        (20, 20, 3.0, 0.9, None),
        (20, 20, 1.1, 0.99, None),
        (12, 4, 1.3, 0.95, 1e6),
        (50, 10, 1.2, 0.9, None),
    ]:
        a, b, q, r, g = problem(rng, n, m, rho, gamma, cond)
        s = np.sqrt(g)
        p = sla.solve_discrete_are(s * a, s * b, q, r)
        dare.append({"a": a.tolist(), "b": b.tolist(), "q": q.tolist(), "r": r.tolist(), "gamma": g, "p": p.tolist()})
    lyap = []
    for n, rho, gamma in [(2, 0.9, 1.0), (10, 1.05, 0.9), (30, 0.99, 0.99)]:
        a = rng.uniform(0.0, 0.3, (n, n))
        a *= rho / max(abs(np.linalg.eigvals(a)))
        w = rng.standard_normal((n, n))
        w = w @ w.T + np.eye(n)
        p = sla.solve_discrete_lyapunov(np.sqrt(gamma) * a.T, w)
        lyap.append({"a": a.tolist(), "w": w.tolist(), "gamma": gamma, "p": p.tolist()})
    out = {
        "made_by": f"scripts/lqr_fixtures.py with numpy {np.__version__}, scipy {scipy.__version__}",
        "dare": dare,
        "lyapunov": lyap,
    }
    path = os.path.join(os.path.dirname(__file__), "..", "crates", "lqr", "tests", "fixtures", "scipy.json")
    with open(path + ".tmp", "w") as f:
        json.dump(out, f)
    os.replace(path + ".tmp", path)
    print(f"wrote {os.path.normpath(path)}: {len(dare)} DARE, {len(lyap)} Lyapunov problems")


if __name__ == "__main__":
    main()
