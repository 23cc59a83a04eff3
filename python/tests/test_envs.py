"""trmrl.envs: Gymnasium's checker, determinism, the vector environment, errors, leaks."""

import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import SyncVectorEnv

import trmrl
from trmrl import envs

FAMILIES = ["walker", "pendulum", "point"]


@pytest.fixture(scope="module")
def walkers():
    return envs.WalkerFamily(seed=0, n_train=12, n_test=4)


@pytest.mark.parametrize("name", FAMILIES)
def test_check_env_passes_without_warnings(name):
    title = {"walker": "Walker", "pendulum": "Pendulum", "point": "Point"}[name]
    # Through gymnasium.make, so that the checker can try the render modes from the spec.
    env = gym.make(f"trmrl/{title}-v0", task_index=1, render_mode="rgb_array").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        if name == "pendulum":
            # Torques in [-2, 2] N m, Gymnasium's own Pendulum-v1 bounds, for which its
            # checker gives the same advice; every other warning still fails the test.
            warnings.filterwarnings("ignore", message=".*symmetric and normalized space")
        check_env(env, skip_render_check=False)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (256, 256, 3)
    assert frame.min() < 255, "the picture is blank"


@pytest.mark.parametrize("name", FAMILIES)
def test_registered_ids_make_the_same_env(name):
    title = {"walker": "Walker", "pendulum": "Pendulum", "point": "Point"}[name]
    env = gym.make(f"trmrl/{title}-v0", task_index=3, split="test", family_seed=2)
    direct = envs.make(name, task_index=3, split="test", family_seed=2)
    assert env.unwrapped.task == direct.task
    o1, info = env.reset(seed=7)
    o2, _ = direct.reset(seed=7)
    assert np.array_equal(o1, o2)
    assert info["split"] == "test" and info["task_index"] == 3
    assert set(info["task"]) == {p[0] for p in direct.family.param_info}


def test_walker_family_has_its_tasks_and_options():
    fam = envs.WalkerFamily(seed=0)
    assert len(fam.train_tasks) == 120 and len(fam.test_tasks) == 30
    names = [p[0] for p in fam.param_info]
    assert len(names) == 37 and any("slope" in n for n in names)
    t = fam.task(5, "test")
    assert t.split == "test" and t.index == 5 and len(t.vector) == 37
    # Only friction varies: every other parameter is the same in all tasks.
    only = envs.WalkerFamily(seed=0, n_train=6, n_test=2, vary=["friction"])
    vecs = np.array([t.vector for t in only.train_tasks])
    varying = {names[j] for j in range(37) if np.ptp(vecs[:, j]) > 0}
    assert varying and all("friction" in n for n in varying), varying
    assert "<mujoco" in fam.mjcf(t)


def test_episodes_are_deterministic_within_and_across_processes(walkers):
    def run():
        env = envs.TrmrlEnv(walkers, walkers.task(2))
        obs, _ = env.reset(seed=11)
        rng = np.random.default_rng(0)
        total = [obs]
        for _ in range(50):
            obs, r, *_ = env.step(rng.uniform(-1, 1, 6).astype(np.float32))
            total.append(obs)
            total.append(np.float32([r]))
        return np.concatenate(total)

    a, b = run(), run()
    assert np.array_equal(a, b)
    code = (
        "import numpy as np, trmrl.envs as e\n"
        "f = e.WalkerFamily(seed=0, n_train=12, n_test=4)\n"
        "env = e.TrmrlEnv(f, f.task(2)); o, _ = env.reset(seed=11)\n"
        "rng = np.random.default_rng(0); out = [o]\n"
        "for _ in range(50):\n"
        "    o, r, *_ = env.step(rng.uniform(-1, 1, 6).astype(np.float32)); out += [o, np.float32([r])]\n"
        "print(np.concatenate(out).tobytes().hex())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert bytes.fromhex(out.stdout.strip()) == a.tobytes()


def test_a_step_reports_the_walkers_speed_which_the_goal_scores():
    fam = envs.WalkerFamily(seed=0, n_train=4, n_test=1, vary=["speed"])
    task = fam.train_tasks[0]
    target = task.params["target_speed"]
    assert 0.25 <= target <= 1.75
    env = envs.TrmrlEnv(fam, task)
    env.reset(seed=3)
    speeds = []
    for _ in range(60):
        _, reward, _, _, info = env.step(env.action_space.sample())
        speed = info["speed"]
        speeds.append(speed)
        # reward = stand * (5 move + 1) / 6 with stand <= 1 and move scored on this speed.
        move = max(0.0, 1.0 - abs(speed - target) / 0.5)
        assert 0.0 <= reward <= (5.0 * move + 1.0) / 6.0 + 1e-6, (reward, speed, target)
    assert np.ptp(speeds) > 0, "the speed never changed"
    _, _, _, _, info = envs.make("point", task_index=0).step(np.zeros(2, np.float32))
    assert "speed" not in info


def test_truncation_at_the_episode_length_and_never_termination():
    env = envs.make("pendulum", task_index=0)
    env.reset(seed=0)
    flags = []
    for _ in range(env.spec_dict["episode_len"]):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        flags.append((term, trunc))
    assert not any(t for t, _ in flags)
    assert [tr for _, tr in flags].index(True) == env.spec_dict["episode_len"] - 1


@pytest.mark.parametrize("threads", [1, 2])
def test_vector_env_equals_single_envs_step_by_step(walkers, threads):
    tasks = walkers.train_tasks[:5]
    vec = envs.TrmrlVectorEnv(walkers, tasks, threads=threads)
    ref = SyncVectorEnv([lambda t=t: envs.TrmrlEnv(walkers, t) for t in tasks])
    assert ref.metadata["autoreset_mode"] == vec.metadata["autoreset_mode"]
    o1, _ = vec.reset(seed=3)
    o2, _ = ref.reset(seed=3)
    assert np.array_equal(o1, o2)
    rng = np.random.default_rng(1)
    # 450 steps cross two episode ends (200 steps each), so autoreset is compared too.
    for step in range(450):
        act = rng.uniform(-1, 1, (5, 6)).astype(np.float32)
        a = vec.step(act)
        b = ref.step(act)
        for x, y in zip(a[:4], b[:4]):
            assert np.array_equal(x, y), step
    assert a[0].dtype == np.float32 and a[1].dtype == np.float64


def test_vector_env_threads_change_no_number(walkers):
    out = []
    for threads in (1, 2):
        vec = envs.make_vec("walker", family=walkers, num_envs=8, threads=threads)
        obs, _ = vec.reset(seed=0)
        rng = np.random.default_rng(5)
        for _ in range(30):
            obs, r, *_ = vec.step(rng.uniform(-1, 1, (8, 6)).astype(np.float32))
        out.append((obs, r))
    assert np.array_equal(out[0][0], out[1][0]) and np.array_equal(out[0][1], out[1][1])


def test_random_rollout_is_seeded_and_thread_independent(walkers):
    a = envs.make_vec("walker", family=walkers, num_envs=4, threads=1).random_rollout(2, seed=9)
    b = envs.make_vec("walker", family=walkers, num_envs=4, threads=2).random_rollout(2, seed=9)
    c = envs.make_vec("walker", family=walkers, num_envs=4, threads=2).random_rollout(2, seed=10)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert ((a >= 0) & (a <= 200)).all(), a  # walker rewards lie in [0, 1] per step


def test_set_tasks_changes_the_physics_at_the_next_reset(walkers):
    vec = envs.TrmrlVectorEnv(walkers, [walkers.task(0), walkers.task(0)])
    vec.reset(seed=[4, 4])
    vec.set_tasks([1], [walkers.task(1, "test")])
    assert vec.tasks[1] == walkers.task(1, "test") and vec.tasks[0] == walkers.task(0)
    obs, _ = vec.reset(seed=[4, 4])
    act = np.full((2, 6), 0.5, dtype=np.float32)
    for _ in range(20):
        obs, *_ = vec.step(act)
    assert not np.array_equal(obs[0], obs[1]), "a different walker moves differently"
    single = envs.TrmrlEnv(walkers, walkers.task(1, "test"))
    o, _ = single.reset(seed=4)
    for _ in range(20):
        o, *_ = single.step(act[0])
    assert np.array_equal(o, obs[1])


def test_bad_input_raises_clear_errors(walkers):
    with pytest.raises(ValueError, match="unknown environment 'hopper'"):
        envs.make("hopper")
    with pytest.raises(IndexError, match="out of range"):
        walkers.task(99)
    with pytest.raises(ValueError, match="split"):
        walkers.task(0, "valid")
    with pytest.raises(ValueError, match="vary"):
        envs.Family("point", vary=["friction"])
    with pytest.raises(ValueError, match="n_train"):
        envs.WalkerFamily(n_train=0)
    with pytest.raises(ValueError, match="bad task"):
        walkers.custom_task([1.0, 2.0])
    env = envs.TrmrlEnv(walkers, walkers.task(0))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="6"):
        env.step(np.zeros(3, dtype=np.float32))
    vec = envs.TrmrlVectorEnv(walkers, walkers.train_tasks[:2])
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"\(2, 6\)"):
        vec.step(np.zeros((3, 6), dtype=np.float32))
    with pytest.raises(IndexError):
        vec.set_tasks([5], [walkers.task(0)])
    points = envs.PointFamily()
    with pytest.raises(ValueError, match="family"):
        vec.set_tasks([0], [points.task(0)])


def test_nan_actions_do_not_poison_the_simulation(walkers):
    env = envs.TrmrlEnv(walkers, walkers.task(0))
    env.reset(seed=0)
    obs, r, *_ = env.step(np.full(6, np.nan, dtype=np.float32))
    assert np.isfinite(obs).all() and np.isfinite(r)


def _rss_mib():
    with open(f"/proc/{os.getpid()}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


def test_no_leak_over_a_million_steps():
    """The binding layer allocates fresh arrays each call; none of it may pile up. The
    point family makes a million steps take seconds (the walker shares every line of the
    binding code)."""
    vec = envs.make_vec("point", num_envs=10, threads=2)
    vec.reset(seed=0)
    act = np.zeros((10, 2), dtype=np.float32)
    for _ in range(5000):
        vec.step(act)
    before = _rss_mib()
    for _ in range(100_000):  # 10 x 100k = a million steps, with autoresets
        vec.step(act)
    grown = _rss_mib() - before
    assert grown < 10, f"resident memory grew by {grown:.1f} MiB over a million steps"


def test_package_metadata():
    assert trmrl.MUJOCO_VERSION == "3.17.0"
    assert envs.episode_seed(3, 0) != envs.episode_seed(3, 1)
