"""The varying-physics task families as Gymnasium environments.

A *family* is a seeded distribution of systems of one kind with its training and test
tasks: :func:`WalkerFamily` (the planar MuJoCo walker with varying mass, inertia, foot
length, joint damping, friction and slope), :func:`PendulumFamily` (swing-up with varying
mass, length and damping) and :func:`PointFamily` (PEARL's 2-D point robot reaching goals
on a half circle). Each returns a :class:`Family`.

* :class:`TrmrlEnv` is one task as a ``gymnasium.Env`` (``float32`` boxes, truncation at
  the episode length, never termination, the task's parameters in ``info``).
* :class:`TrmrlVectorEnv` is ``N`` tasks as a ``gymnasium.vector.VectorEnv`` stepped in
  Rust threads, one call per batch of actions, with next-step autoreset and
  :meth:`TrmrlVectorEnv.set_tasks` to change tasks between episodes.
* ``gymnasium.make("trmrl/Walker-v0", task_index=3, split="test", family_seed=0)`` works
  once ``trmrl`` is imported (also ``trmrl/Pendulum-v0`` and ``trmrl/Point-v0``).

Episode seeds: ``reset(seed=s)`` starts the episode seeded ``episode_seed(s, 0)``, each
later ``reset()`` the next one, ``episode_seed(s, 1)``, ... The vector environment follows
the same rule per sub-environment (``reset(seed=s)`` seeds sub-environment ``i`` with
``s + i``, as Gymnasium's vector environments do), so it equals a list of single ones.
"""

from __future__ import annotations

from typing import Any, Iterable, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _native
from ._native import Family, Task, episode_seed

__all__ = [
    "Family",
    "Task",
    "WalkerFamily",
    "PendulumFamily",
    "PointFamily",
    "TrmrlEnv",
    "TrmrlVectorEnv",
    "make",
    "make_vec",
    "episode_seed",
    "register_envs",
]

_SEED_LIMIT = 2**63


def WalkerFamily(
    seed: int = 0,
    n_train: int = 120,
    n_test: int = 30,
    vary: Sequence[str] | None = None,
) -> Family:
    """The walker family: ``n_train`` training and ``n_test`` test walkers drawn from
    ``seed``. ``vary`` keeps only the named kinds of variation (``"density"``,
    ``"friction"``, ``"damping"``, ``"foot"``, ``"slope"``, ``"speed"``); by default the
    authors' five vary, and the target speed (``"speed"``, not theirs) stays off."""
    return Family("walker", seed, n_train, n_test, None if vary is None else list(vary))


def PendulumFamily(seed: int = 0, n_train: int | None = None, n_test: int | None = None) -> Family:
    """The pendulum swing-up family (varying mass, length and damping)."""
    return Family("pendulum", seed, n_train, n_test)


def PointFamily(seed: int = 0, n_train: int | None = None, n_test: int | None = None) -> Family:
    """PEARL's point-robot family (goals on a half circle)."""
    return Family("point", seed, n_train, n_test)


def _spaces(spec: dict) -> tuple[spaces.Box, spaces.Box]:
    # Observations are unbounded (velocities); the largest float32 says so without the
    # checker's warning about infinite bounds.
    big = np.finfo(np.float32).max
    obs = spaces.Box(-big, big, shape=(spec["obs_dim"],), dtype=np.float32)
    act = spaces.Box(
        np.asarray(spec["act_low"], dtype=np.float32),
        np.asarray(spec["act_high"], dtype=np.float32),
        dtype=np.float32,
    )
    return obs, act


def _task_info(task: Task) -> dict[str, Any]:
    return {"task": task.params, "task_index": task.index, "split": task.split}


class TrmrlEnv(gym.Env):
    """One task of a family as a Gymnasium environment.

    Observations and actions are ``float32``; actions are clipped to the action box;
    episodes are truncated after ``spec["episode_len"]`` steps (200 for the walker) and
    never terminate. ``info`` carries the task's parameters, and after a step the
    environment's measures (the walker's ``speed`` along the floor, m/s, which a task's
    ``target_speed`` asks for). ``render_mode="rgb_array"``
    draws the state as the command line's ``env rollout`` pictures do.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 40}

    def __init__(
        self,
        family: Family,
        task: Task,
        render_mode: str | None = None,
        render_size: int = 256,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self._env = _native.Env(family, task)
        self.family = family
        spec = self._env.spec
        self.spec_dict = spec
        self.observation_space, self.action_space = _spaces(spec)
        self.metadata = dict(self.metadata, render_fps=round(1.0 / spec["control_dt"]))
        self.render_mode = render_mode
        self.render_size = int(render_size)
        self._base: int | None = None
        self._episode = 0

    @property
    def task(self) -> Task:
        """The task being simulated."""
        return self._env.task

    def set_task(self, task: Task) -> None:
        """Switches to ``task`` (same family) from the next ``reset`` on."""
        self._env.set_task(task)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options and "task" in options:
            self._env.set_task(options["task"])
        if seed is not None:
            self._base, self._episode = int(seed), 0
        elif self._base is None:
            self._base, self._episode = int(self.np_random.integers(0, _SEED_LIMIT)), 0
        else:
            self._episode += 1
        obs = self._env.reset(episode_seed(self._base, self._episode))
        return obs, _task_info(self._env.task)

    def step(self, action):
        action = np.asarray(action, dtype=np.float32).reshape(-1)
        obs, reward, terminated, truncated = self._env.step(action)
        info = _task_info(self._env.task)
        info.update(self._env.measures)
        return obs, reward, terminated, truncated, info

    def render(self):
        if self.render_mode == "rgb_array":
            return self._env.render(self.render_size)
        return None


class TrmrlVectorEnv(VectorEnv):
    """``N`` tasks of one family stepped together in Rust threads.

    One call steps every sub-environment (NumPy arrays in and out, no per-environment
    Python work), on ``threads`` threads; the numbers do not depend on ``threads``.
    Autoreset is Gymnasium's next-step mode: the step after a sub-environment's episode
    ends resets it (its action is ignored, reward 0, both flags off).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"]}

    def __init__(
        self,
        family: Family,
        tasks: Iterable[Task],
        threads: int = 1,
        render_mode: str | None = None,
        render_size: int = 256,
    ):
        tasks = list(tasks)
        self._venv = _native.VecEnv(family, tasks, int(threads))
        self.family = family
        self.num_envs = len(tasks)
        spec = self._venv.spec
        self.single_observation_space, self.single_action_space = _spaces(spec)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = dict(self.metadata, render_fps=round(1.0 / spec["control_dt"]))
        self.render_mode = render_mode
        self.render_size = int(render_size)

    @property
    def tasks(self) -> list[Task]:
        """The task of each sub-environment."""
        return self._venv.tasks

    @property
    def threads(self) -> int:
        return self._venv.threads

    def set_tasks(self, indices: Sequence[int], tasks: Sequence[Task]) -> None:
        """Switches sub-environment ``indices[j]`` to ``tasks[j]``; each change takes effect
        at that sub-environment's next reset (its autoreset, or :meth:`reset`)."""
        self._venv.set_tasks([int(i) for i in indices], list(tasks))

    def random_rollout(self, episodes: int, seed: int = 0) -> np.ndarray:
        """Mean return of ``episodes`` episodes of uniformly random actions in each
        sub-environment, run entirely in Rust (the random-policy baseline of a task set).
        The next :meth:`step` autoresets every sub-environment."""
        return self._venv.random_rollout(int(episodes), int(seed))

    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict | None = None):
        super().reset(seed=seed if isinstance(seed, int) else None)
        n = self.num_envs
        if seed is None:
            seeds = [int(s) for s in self.np_random.integers(0, _SEED_LIMIT, size=n)]
        elif isinstance(seed, int):
            seeds = [seed + i for i in range(n)]
        else:
            seed = list(seed)
            if len(seed) != n:
                raise ValueError(f"{len(seed)} seeds given for {n} sub-environments")
            seeds = [
                int(self.np_random.integers(0, _SEED_LIMIT)) if s is None else int(s)
                for s in seed
            ]
        if any(s < 0 for s in seeds):
            raise ValueError("seeds must be non-negative")
        if options and "tasks" in options:
            self.set_tasks(range(n), options["tasks"])
        obs = self._venv.reset(seeds)
        return obs, {}

    def step(self, actions):
        actions = np.ascontiguousarray(actions, dtype=np.float32)
        if actions.ndim == 1 and self.num_envs == 1:
            actions = actions.reshape(1, -1)
        obs, rewards, terminated, truncated = self._venv.step(actions)
        return obs, rewards, terminated, truncated, {}

    def render(self):
        if self.render_mode == "rgb_array":
            return tuple(self._venv.render(i, self.render_size) for i in range(self.num_envs))
        return None


def _family(name: str, family: Family | None, family_seed: int, **family_kwargs) -> Family:
    if family is not None:
        if family_kwargs:
            raise ValueError(f"pass either family= or {sorted(family_kwargs)}, not both")
        if family.name != name:
            raise ValueError(f"family= is a '{family.name}' family, not '{name}'")
        return family
    return Family(name, family_seed, **family_kwargs)


def make(
    name: str,
    task: Task | None = None,
    family: Family | None = None,
    task_index: int = 0,
    split: str = "train",
    family_seed: int = 0,
    render_mode: str | None = None,
    **family_kwargs,
) -> TrmrlEnv:
    """One environment of family ``name`` (``"walker"``, ``"pendulum"``, ``"point"``):
    ``task`` if given, else task ``task_index`` of ``split`` of ``family`` (made from
    ``family_seed`` and ``family_kwargs`` such as ``n_train``, ``vary`` when not given)."""
    fam = _family(name, family, family_seed, **family_kwargs)
    if task is None:
        task = fam.task(task_index, split)
    return TrmrlEnv(fam, task, render_mode=render_mode)


def make_vec(
    name: str,
    tasks: Sequence[Task] | None = None,
    family: Family | None = None,
    num_envs: int | None = None,
    split: str = "train",
    family_seed: int = 0,
    threads: int = 1,
    **family_kwargs,
) -> TrmrlVectorEnv:
    """A vector environment of family ``name``: over ``tasks`` if given, else over the
    first ``num_envs`` tasks of ``split`` (all of them by default)."""
    fam = _family(name, family, family_seed, **family_kwargs)
    if tasks is None:
        pool = fam.train_tasks if split == "train" else fam.test_tasks
        if split not in ("train", "test"):
            raise ValueError(f"split must be 'train' or 'test', got {split!r}")
        tasks = pool if num_envs is None else pool[:num_envs]
        if num_envs is not None and num_envs > len(pool):
            raise ValueError(f"num_envs={num_envs} but the {split} split has {len(pool)} tasks")
    return TrmrlVectorEnv(fam, tasks, threads=threads)


_IDS = {"Walker": "walker", "Pendulum": "pendulum", "Point": "point"}


def _registered(name: str, **kwargs) -> TrmrlEnv:
    return make(name, **kwargs)


def register_envs() -> None:
    """Registers ``trmrl/Walker-v0``, ``trmrl/Pendulum-v0`` and ``trmrl/Point-v0``
    (``import trmrl`` does it). ``gymnasium.make`` passes ``task_index``, ``split``,
    ``family_seed``, ``render_mode`` and family options through."""
    for title, name in _IDS.items():
        env_id = f"trmrl/{title}-v0"
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=_registered, kwargs={"name": name})
