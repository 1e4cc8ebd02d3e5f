"""Simulated Crazyflie 2.x: MJCF, config, fast JAX / MJX / MuJoCo-C backends, the PWM rule.

On a headless machine MuJoCo's renderer needs EGL or OSMesa; when ``MUJOCO_GL`` is unset and
there is no display, it is set to ``egl`` here (before ``mujoco`` is imported by the submodules).
"""

import os as _os

if "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY"):
    _os.environ["MUJOCO_GL"] = "egl"
