"""The layers hold at run time too (``lint-imports`` in ``make test`` checks them statically): the core needs
only numpy, scipy, shapely and numba."""

from __future__ import annotations

import subprocess
import sys

BLOCK = ["torch", "highway_env", "gymnasium", "matplotlib", "stable_baselines3", "pygame"]


def test_core_visibility_runs_without_the_simulation_stack():
    code = (
        "import sys\n"
        f"for m in {BLOCK!r}: sys.modules[m] = None  # importing any of them now raises ImportError\n"
        "import numpy as np, simvis\n"
        "v = simvis.visibility(np.array([[9., 4., 1.9, 12., 2.5, 3.8, 0.], [5., 8., .8, 4.6, 1.9, 1.6, 0.]]),"
        " origin=(0, 0, 1.8))\n"
        "assert v.shape == (2,) and v[0] == 1.0 and 0 < v[1] < 1, v\n"
        "import simvis.lidar, simvis.datasets.kitti_visibility\n"
        f"assert not any(m in sys.modules and sys.modules[m] is not None for m in {BLOCK!r})\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
