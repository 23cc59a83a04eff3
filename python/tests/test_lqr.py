"""trmrl.lqr against SciPy and the committed fixtures, and its error paths."""

import json
import pathlib
import threading
import time

import numpy as np
import pytest
import scipy.linalg

from trmrl import lqr

FIXTURES = pathlib.Path(__file__).resolve().parents[2] / "crates/lqr/tests/fixtures/scipy.json"


def random_problem(n, m, seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, n)) / np.sqrt(n) * 1.1
    b = rng.normal(size=(n, m))
    q = np.eye(n)
    r = np.eye(m)
    return a, b, q, r


def dare_rhs(a, b, q, r, p, g):
    s = r + g * b.T @ p @ b
    return q + g * a.T @ p @ a - g * g * a.T @ p @ b @ np.linalg.solve(s, b.T @ p @ a)


@pytest.fixture(scope="module")
def fixtures():
    return json.loads(FIXTURES.read_text())


def test_dare_matches_the_committed_scipy_fixtures(fixtures):
    assert len(fixtures["dare"]) >= 5
    for case in fixtures["dare"]:
        a, b, q, r = (np.array(case[k]) for k in "abqr")
        p, gain, residual = lqr.solve_dare(a, b, q, r, gamma=case["gamma"])
        want = np.array(case["p"])
        assert np.allclose(p, want, rtol=1e-8, atol=1e-10 * np.abs(want).max()), case["gamma"]
        assert residual < 1e-9
        g = case["gamma"]
        k_want = -g * np.linalg.solve(r + g * b.T @ p @ b, b.T @ p @ a)
        assert np.allclose(gain, k_want, rtol=1e-8, atol=1e-10)


def test_lyapunov_matches_the_committed_scipy_fixtures(fixtures):
    for case in fixtures["lyapunov"]:
        a, w = np.array(case["a"]), np.array(case["w"])
        p, residual = lqr.solve_lyapunov(a, w, gamma=case["gamma"])
        want = np.array(case["p"])
        assert np.allclose(p, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())
        assert residual < 1e-10


@pytest.mark.parametrize("n,m,gamma", [(4, 2, 1.0), (20, 5, 0.9), (50, 10, 0.99)])
def test_dare_matches_live_scipy(n, m, gamma):
    a, b, q, r = random_problem(n, m, seed=n)
    p, gain, _ = lqr.solve_dare(a, b, q, r, gamma=gamma)
    s = np.sqrt(gamma)
    want = scipy.linalg.solve_discrete_are(s * a, s * b, q, r)
    assert np.allclose(p, want, rtol=1e-7, atol=1e-9 * np.abs(want).max())
    assert np.allclose(p, dare_rhs(a, b, q, r, p, gamma), rtol=1e-8, atol=1e-8)
    # The closed loop of the gain is stable after discounting.
    assert s * lqr.spectral_radius(a + b @ gain) < 1


def test_warm_start_from_a_near_gain_gives_the_same_answer():
    a, b, q, r = random_problem(12, 3, seed=5)
    p, gain, _ = lqr.solve_dare(a, b, q, r, gamma=0.95)
    p2, gain2, res = lqr.solve_dare_warm(a + 1e-4, b, q, r, gain, gamma=0.95)
    p3, _, _ = lqr.solve_dare(a + 1e-4, b, q, r, gamma=0.95)
    assert np.allclose(p2, p3, rtol=1e-9, atol=1e-9) and res < 1e-9
    # A gain that leaves an unstable mode alone cannot start the iteration.
    with pytest.raises(lqr.UnstableError, match="warm-start gain"):
        lqr.solve_dare_warm(1.5 * np.eye(2), np.eye(2), np.eye(2), np.eye(2), np.zeros((2, 2)))


def test_lyapunov_matches_live_scipy_with_the_transpose():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(30, 30)) / 10
    w = np.eye(30)
    p, _ = lqr.solve_lyapunov(a, w, gamma=0.9)
    want = scipy.linalg.solve_discrete_lyapunov(np.sqrt(0.9) * a.T, w)
    assert np.allclose(p, want, rtol=1e-10, atol=1e-12)


def test_stabilizability_and_radius():
    a = np.diag([2.0, 0.5])
    assert lqr.spectral_radius(a) == pytest.approx(2.0)
    assert lqr.is_stabilizable(a, np.array([[1.0], [0.0]]))
    assert not lqr.is_stabilizable(a, np.array([[0.0], [1.0]]))
    # Discounting can make the unreachable mode harmless: sqrt(0.2) * 2 < 1.
    assert lqr.is_stabilizable(a, np.array([[0.0], [1.0]]), gamma=0.2)


@pytest.mark.parametrize(
    "args,exc,words",
    [
        ((np.eye(2), np.ones((3, 1)), np.eye(2), np.eye(1)), ValueError, "shape"),
        ((np.eye(2), np.ones((2, 1)), np.eye(2), -np.eye(1)), ValueError, "positive definite"),
        ((np.eye(2), np.ones((2, 1)), np.eye(2), np.eye(1) * np.nan), ValueError, "non-finite"),
        ((np.eye(2), np.ones((2, 1)), -np.eye(2), np.eye(1)), ValueError, "semidefinite"),
        ((np.diag([2.0, 0.5]), np.array([[0.0], [1.0]]), np.eye(2), np.eye(1)), lqr.NotStabilizableError, "not stabilizable"),
        ((np.ones(3), np.ones((3, 1)), np.eye(3), np.eye(1)), ValueError, "2-dimensional"),
    ],
)
def test_bad_problems_raise_the_right_exception(args, exc, words):
    with pytest.raises(exc, match=words):
        lqr.solve_dare(*args)


def test_error_classes():
    assert issubclass(lqr.NotStabilizableError, ValueError)
    assert issubclass(lqr.UnstableError, ValueError)
    with pytest.raises(ValueError, match="gamma"):
        lqr.solve_dare(np.eye(1), np.eye(1), np.eye(1), np.eye(1), gamma=1.5)
    with pytest.raises(lqr.UnstableError, match="unstable"):
        lqr.solve_lyapunov(np.eye(2) * 1.2, np.eye(2))
    with pytest.raises(ValueError, match="shape"):
        lqr.solve_lyapunov(np.eye(2), np.eye(3))
    with pytest.raises(ValueError, match="square"):
        lqr.spectral_radius(np.ones((2, 3)))


def test_the_gil_is_released_during_a_solve():
    """A second Python thread keeps running while a large DARE is solved."""
    a, b, q, r = random_problem(250, 20, seed=3)
    t0 = time.perf_counter()
    lqr.solve_dare(a, b, q, r, gamma=0.99)
    one = time.perf_counter() - t0

    ticks = []
    stop = threading.Event()

    def ticker():
        while not stop.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.001)

    th = threading.Thread(target=ticker)
    th.start()
    time.sleep(0.01)
    start = time.perf_counter()
    for _ in range(3):
        lqr.solve_dare(a, b, q, r, gamma=0.99)
    end = time.perf_counter()
    stop.set()
    th.join()
    during = [t for t in ticks if start < t < end]
    gaps = np.diff([start] + during + [end])
    # With the GIL held the ticker would stall for a whole solve at a time.
    assert len(during) >= 5, (len(during), one)
    assert gaps.max() < max(0.5 * one, 0.05), (gaps.max(), one)
