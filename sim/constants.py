"""Names, motor geometry and termination reasons of the simulated Crazyflie 2.x.

MuJoCo ids are resolved once per compiled model by :func:`resolve_ids` (names live here, ids in the
returned :class:`ModelIds`), as MuJoCo Playground envs do.

Motor layout (crazyflie-firmware ``power_distribution_quadrotor.c``, "X" configuration, body x
forward, y left, z up): M1 front-right, M2 back-right, M3 back-left, M4 front-left. M1 and M3 spin
counter-clockwise seen from above, so their drag torque on the body is -z; M2 and M4 clockwise (+z).
Mixer check: ``m1 = T - r - p - y``: more roll torque (about +x) needs more thrust on the left
(M3, M4), more pitch torque (about +y, nose down) more on the back (M2, M3), more yaw torque (+z)
more on M2 and M4.

Attitude signs: the simulator's true and estimated attitudes are quaternions whose ZYX Euler
angles (:func:`sim.dynamics.euler_from_quat`) have positive roll lifting the left side and
positive pitch lowering the nose (a right-handed turn about body +y). The firmware logs
``stabilizer.pitch`` the other way round, positive NOSE UP (``kalman_core.c``
``kalmanCoreExternalizeState``: "pitch is inverted for legacy CF2 body coordinate system"; for
the complementary filter ``sensfusion6GetEulerRPY`` takes ``asin(2 (qx qz - qw qy))``, the same
sign), and the gyro, roll and yaw as they are. The simulated log follows the firmware:
:data:`LOG_PITCH_SIGN`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

XML_PATH = __file__.rsplit("/", 1)[0] + "/xmls/crazyflie.xml"
BODY = "cf2"
ROOT_JOINT = "root"
FLOOR = "floor"
ROTOR_SITES = ("m1", "m2", "m3", "m4")
ACTUATORS = ("m1", "m2", "m3", "m4")
LEGS = ("leg1", "leg2", "leg3", "leg4")
IMU_SITE = "imu"
HOME_KEY = "home"

# rotor (x, y) signs in units of rotor_xy, and the sign of each rotor's yaw drag torque
ROTOR_SIGNS_XY = np.array([[1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0], [1.0, 1.0]])
YAW_SIGNS = np.array([-1.0, 1.0, -1.0, 1.0])

# logged pitch = LOG_PITCH_SIGN * ZYX Euler pitch: the firmware's stabilizer.pitch is positive nose
# up, the ZYX pitch positive nose down (module docstring); roll, yaw and the gyro keep their signs
LOG_PITCH_SIGN = -1.0
LOG_EULER_SIGNS = np.array([1.0, LOG_PITCH_SIGN, 1.0])

# termination reasons, EnvState.reason indexes this tuple
REASONS = ("running", "angle_limit", "crash", "left_room", "time_cap", "no_liftoff")
RUNNING, ANGLE_LIMIT, CRASH, LEFT_ROOM, TIME_CAP, NO_LIFTOFF = range(len(REASONS))


class ModelIds(NamedTuple):
    body: int
    root_qpos: int  # address of the free joint in qpos (pos 3, quat 4)
    root_qvel: int  # address in qvel (lin vel world 3, ang vel body 3)
    floor: int
    rotor_sites: tuple[int, ...]
    actuators: tuple[int, ...]
    legs: tuple[int, ...]


def resolve_ids(model) -> ModelIds:
    """Ids of the named elements in a compiled ``mujoco.MjModel`` (or ``mjx.Model``)."""
    import mujoco

    def ident(kind, name):
        i = mujoco.mj_name2id(model, kind, name)
        if i < 0:
            raise KeyError(f"{name!r} not found in the model")
        return i

    jnt = ident(mujoco.mjtObj.mjOBJ_JOINT, ROOT_JOINT)
    return ModelIds(
        body=ident(mujoco.mjtObj.mjOBJ_BODY, BODY),
        root_qpos=int(model.jnt_qposadr[jnt]),
        root_qvel=int(model.jnt_dofadr[jnt]),
        floor=ident(mujoco.mjtObj.mjOBJ_GEOM, FLOOR),
        rotor_sites=tuple(ident(mujoco.mjtObj.mjOBJ_SITE, n) for n in ROTOR_SITES),
        actuators=tuple(ident(mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in ACTUATORS),
        legs=tuple(ident(mujoco.mjtObj.mjOBJ_GEOM, n) for n in LEGS),
    )
