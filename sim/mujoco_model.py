"""Loads ``xmls/crazyflie.xml`` with every number taken from a :class:`SimConfig` (via ``MjSpec``).

The XML holds the geometry and defaults; this module overwrites mass, inertia, rotor and leg
positions, motor time constant, yaw-torque gears, timestep, gravity and room walls from the config,
so the C and MJX backends run exactly the body the fast backend integrates.
"""

from __future__ import annotations

import mujoco
import numpy as np

from sim import constants
from sim.config import SimConfig, validate


def _spec(cfg: SimConfig) -> mujoco.MjSpec:
    validate(cfg)
    spec = mujoco.MjSpec.from_file(constants.XML_PATH)
    spec.option.timestep = 1.0 / cfg.physics_hz
    spec.option.gravity = [0.0, 0.0, -cfg.gravity]
    body = spec.body(constants.BODY)
    inertia = np.asarray(cfg.inertia, np.float64).reshape(3, 3)
    body.mass = cfg.mass
    body.fullinertia = [
        inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]
    ]  # fmt: skip
    body.pos = [0.0, 0.0, cfg.leg_radius - cfg.leg_z]
    for i, (site, leg, act) in enumerate(
        zip(constants.ROTOR_SITES, constants.LEGS, constants.ACTUATORS, strict=True)
    ):
        sx, sy = constants.ROTOR_SIGNS_XY[i] * cfg.rotor_xy
        spec.site(site).pos = [sx, sy, 0.0]
        g = spec.geom(leg)
        g.pos = [sx, sy, cfg.leg_z]
        g.size = [cfg.leg_radius, 0.0, 0.0]
        a = spec.actuator(act)
        a.dynprm[0] = cfg.motor_tau
        a.gear = [0.0, 0.0, 1.0, 0.0, 0.0, constants.YAW_SIGNS[i] * cfg.torque_per_thrust]
        a.ctrlrange = [0.0, 1.0]
        a.actrange = [0.0, 1.0]
    hx, hy, hz = (0.5 * s for s in cfg.room_size)
    for name, pos, size in (
        ("wall_px", [hx, 0, hz], [0.005, hy, hz]),
        ("wall_nx", [-hx, 0, hz], [0.005, hy, hz]),
        ("wall_py", [0, hy, hz], [hx, 0.005, hz]),
        ("wall_ny", [0, -hy, hz], [hx, 0.005, hz]),
    ):
        spec.geom(name).pos = pos
        spec.geom(name).size = size
    spec.geom(constants.FLOOR).size = [hx, hy, 0.05]
    spec.key(constants.HOME_KEY).qpos = [0.0, 0.0, cfg.leg_radius - cfg.leg_z, 1.0, 0.0, 0.0, 0.0]
    return spec


def load_model(cfg: SimConfig) -> mujoco.MjModel:
    """Compiled ``MjModel`` of the config's Crazyflie (timestep = ``1 / physics_hz``)."""
    return _spec(cfg).compile()


def model_xml(cfg: SimConfig) -> str:
    """The patched MJCF as text (for inspection or other tools)."""
    return _spec(cfg).to_xml()
