"""trmrl: task-relevant models for control, from Python.

* :mod:`trmrl.lqr`: discounted Riccati and Lyapunov solvers on NumPy arrays.
* :mod:`trmrl.envs`: the varying-physics task families (walker, pendulum, point) as
  Gymnasium environments, single and vectorized (stepped in Rust threads).

Importing the package registers ``trmrl/Walker-v0``, ``trmrl/Pendulum-v0`` and
``trmrl/Point-v0`` with Gymnasium.
"""

from __future__ import annotations

import ctypes
import importlib.util
import os

MUJOCO_VERSION = "3.17.0"


def _load_mujoco() -> None:
    """Loads ``libmujoco.so.3.17.0`` from the PyPI ``mujoco`` wheel before the extension.

    The extension module asks the dynamic loader for that library by its soname; a library
    of that soname already in the process satisfies it, so the wheel's copy is loaded first
    and nothing has to be on ``LD_LIBRARY_PATH``.
    """
    spec = importlib.util.find_spec("mujoco")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError(
            f"trmrl needs the PyPI package mujoco=={MUJOCO_VERSION} for its walker: "
            f"pip install mujoco=={MUJOCO_VERSION}"
        )
    folder = list(spec.submodule_search_locations)[0]
    lib = os.path.join(folder, f"libmujoco.so.{MUJOCO_VERSION}")
    if not os.path.exists(lib):
        found = sorted(f for f in os.listdir(folder) if f.startswith("libmujoco.so"))
        raise ImportError(
            f"trmrl needs MuJoCo {MUJOCO_VERSION}, but the installed mujoco package ships "
            f"{', '.join(found) or 'no libmujoco'}: pip install mujoco=={MUJOCO_VERSION}"
        )
    ctypes.CDLL(lib, mode=ctypes.RTLD_GLOBAL)


_load_mujoco()

from . import envs, lqr  # noqa: E402

envs.register_envs()

__all__ = ["envs", "lqr", "MUJOCO_VERSION"]
