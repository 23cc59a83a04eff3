#!/usr/bin/env python3
"""Control steps per second of the walker MJCF with the Python `mujoco` bindings.

The side-by-side baseline for `cargo bench -p trmrl-walker --bench steps` (issue 3): the
same model file, the same 10 physics steps per control step, random controls in [-1, 1],
episodes of 200 control steps from DMC's random initial pose, one thread.

    target/release/trmrl env info --env walker --xml /tmp/walker.xml
    python3 -m venv .venv-bench && .venv-bench/bin/pip install mujoco==3.17.0 numpy
    .venv-bench/bin/python scripts/bench_walker_python.py /tmp/walker.xml

Prints control steps per second (median of 5 runs) and the time of an in-place parameter
change plus mj_setConst and mj_resetData (what a task switch costs without XML).
"""
import statistics
import sys
import time

import mujoco
import numpy as np


def main():
    path = sys.argv[1] if len(sys.argv) > 1 else "/tmp/walker.xml"
    episodes = int(sys.argv[2]) if len(sys.argv) > 2 else 20
    model = mujoco.MjModel.from_xml_path(path)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    ctrl = rng.uniform(-1.0, 1.0, size=(200, model.nu))
    rates = []
    for _ in range(5):
        t0 = time.perf_counter()
        for ep in range(episodes):
            # DMC's walker reset, as the Rust environment does: hinges uniform in their
            # ranges, torso pitch uniform in [-pi, pi].
            mujoco.mj_resetData(model, data)
            data.qpos[2] = rng.uniform(-np.pi, np.pi)
            data.qpos[3:] = rng.uniform(model.jnt_range[3:, 0], model.jnt_range[3:, 1])
            mujoco.mj_forward(model, data)
            for t in range(200):
                data.ctrl[:] = ctrl[t]
                mujoco.mj_step(model, data, nstep=10)
                # The observation a Python environment would read each step.
                _ = (data.xmat[1:, [0, 2]].copy(), data.xpos[1, 2], data.qvel.copy(),
                     data.sensordata[0])
        rates.append(episodes * 200 / (time.perf_counter() - t0))
    print(f"python mujoco {mujoco.__version__}: {statistics.median(rates):.0f} control steps/s "
          f"(10 substeps; runs {', '.join(f'{r:.0f}' for r in rates)})")

    reps = 2000
    t0 = time.perf_counter()
    for i in range(reps):
        model.body_mass[1:] *= 1.0 + 1e-6 * (i % 2 * 2 - 1)
        model.geom_friction[1:, 0] *= 1.0
        model.dof_damping[3:] *= 1.0
        mujoco.mj_setConst(model, data)
        mujoco.mj_resetData(model, data)
        mujoco.mj_forward(model, data)
    print(f"in-place task switch + reset: {(time.perf_counter() - t0) / reps * 1e6:.1f} us")


if __name__ == "__main__":
    main()
