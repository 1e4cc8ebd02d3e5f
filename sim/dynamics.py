"""Pure JAX rotor, battery, rigid-body and floor-contact models of the Crazyflie 2.x.

Everything here is a pure function of arrays plus a :class:`Params` of constants derived once from
:class:`sim.config.SimConfig`; the fast backend composes them into a substep and the MJX/C backends
reuse the rotor and battery parts so all backends share one actuation model.

Conventions: quaternions ``[w, x, y, z]`` rotating body to world (MuJoCo's); body x forward,
y left, z up; linear velocity in the world frame, angular velocity in the body frame (as MuJoCo's
free joint). The integrator is semi-implicit Euler, the same as MuJoCo's ``Euler``: velocities
first, positions with the new velocities.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sim import constants
from sim.config import SimConfig


class Params(NamedTuple):
    """Constants of the model as numpy arrays (captured by traced code as small literals)."""

    mass: float
    gravity: float
    inertia: np.ndarray  # [3, 3]
    inertia_inv: np.ndarray  # [3, 3]
    rotor_pos: np.ndarray  # [4, 3] rotor sites in the body frame
    yaw_coef: np.ndarray  # [4] signed torque per thrust
    leg_pos: np.ndarray  # [4, 3] contact points in the body frame
    thrust_poly: tuple[float, float, float]
    rpm_poly: tuple[float, float]
    motor_tau: float
    pwm_step: float
    v_ref: float
    rotor_drag: np.ndarray  # [3] per rotor speed, body frame (0 when switched off)


def make_params(cfg: SimConfig) -> Params:
    """Derives :class:`Params` from a config (pure)."""
    inertia = np.asarray(cfg.inertia, np.float64).reshape(3, 3)
    a = cfg.rotor_xy
    xy = constants.ROTOR_SIGNS_XY * a
    rotor_pos = np.concatenate([xy, np.zeros((4, 1))], axis=1)
    leg_pos = np.concatenate([xy, np.full((4, 1), cfg.leg_z)], axis=1)
    drag = np.array([cfg.rotor_drag_xy, cfg.rotor_drag_xy, cfg.rotor_drag_z])
    return Params(
        mass=float(cfg.mass),
        gravity=float(cfg.gravity),
        inertia=inertia.astype(np.float32),
        inertia_inv=np.linalg.inv(inertia).astype(np.float32),
        rotor_pos=rotor_pos.astype(np.float32),
        yaw_coef=(constants.YAW_SIGNS * cfg.torque_per_thrust).astype(np.float32),
        leg_pos=leg_pos.astype(np.float32),
        thrust_poly=tuple(float(c) for c in cfg.thrust_poly),
        rpm_poly=tuple(float(c) for c in cfg.rpm_poly),
        motor_tau=float(cfg.motor_tau),
        pwm_step=float(2 ** (16 - cfg.pwm_bits)),
        v_ref=float(cfg.thrust_ref_voltage),
        rotor_drag=(drag * float(cfg.rotor_drag)).astype(np.float32),
    )


# --- quaternions ---------------------------------------------------------------------------------


def quat_mul(p, q):
    """Hamilton product ``p ⊗ q`` of ``[..., 4]`` quaternions."""
    pw, px, py, pz = jnp.moveaxis(p, -1, 0)
    qw, qx, qy, qz = jnp.moveaxis(q, -1, 0)
    return jnp.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_to_mat(q):
    """Rotation matrix ``[..., 3, 3]`` (body to world) of a unit quaternion ``[..., 4]``."""
    w, x, y, z = jnp.moveaxis(q, -1, 0)
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def quat_integrate(q, omega_body, h):
    """``q ⊗ exp(omega h / 2)``, renormalised (MuJoCo's ``mju_quatIntegrate``)."""
    angle = jnp.sqrt(sum_last(omega_body * omega_body))[..., None] * h
    safe = jnp.where(angle > 1e-12, angle, 1.0)
    sin, cos = sincos(0.5 * angle)
    axis_scale = jnp.where(angle > 1e-12, sin / safe * h, 0.5 * h)
    dq = jnp.concatenate([cos, omega_body * axis_scale], -1)
    out = quat_mul(q, dq)
    return out / jnp.sqrt(sum_last(out * out))[..., None]


_PIO2_HI = 1.5703125  # pi/2 split so that q * _PIO2_HI is exact in float32 (Cody-Waite)
_PIO2_LO = float(np.pi / 2 - 1.5703125)


def sincos(x):
    """``(sin x, cos x)`` by reduction to ``[-pi/4, pi/4]`` and Taylor polynomials, elementwise.

    Written out because XLA:CPU's ``sin``/``cos`` do not vectorise (~4.5 ns an element against
    ~0.3 here). Error below 3e-7 for ``|x| < 1e4`` (float32).
    """
    q = jnp.round(x * (2.0 / np.pi))
    r = (x - q * _PIO2_HI) - q * _PIO2_LO
    r2 = r * r
    s = r + r * r2 * (-1 / 6 + r2 * (1 / 120 + r2 * (-1 / 5040 + r2 * (1 / 362880))))
    c = 1.0 + r2 * (-0.5 + r2 * (1 / 24 + r2 * (-1 / 720 + r2 * (1 / 40320))))
    k = q.astype(jnp.int32) & 3  # quadrant: rotate (s, c) by k quarter turns
    sin = jnp.where(k == 0, s, jnp.where(k == 1, c, jnp.where(k == 2, -s, -c)))
    cos = jnp.where(k == 0, c, jnp.where(k == 1, -s, jnp.where(k == 2, -c, s)))
    return sin, cos


def euler_from_quat(q):
    """ZYX Euler angles ``[..., 3]`` = (roll, pitch, yaw) in radians of ``[..., 4]`` quaternions."""
    w, x, y, z = jnp.moveaxis(q, -1, 0)
    roll = atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    s = jnp.clip(2 * (w * y - z * x), -1.0, 1.0)
    pitch = atan2(s, jnp.sqrt(jnp.maximum(1.0 - s * s, 0.0)))  # arcsin
    yaw = atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return jnp.stack([roll, pitch, yaw], -1)


def atan2(y, x):
    """``arctan2(y, x)`` elementwise by octant reduction and the Cephes ``atanf`` polynomial.

    XLA:CPU's ``atan2`` and ``asin`` do not vectorise (~26 and ~16 ns an element). Error below
    5e-7 rad (float32); ``atan2(0, 0) = 0``.
    """
    ax, ay = jnp.abs(x), jnp.abs(y)
    hi, lo = jnp.maximum(ax, ay), jnp.minimum(ax, ay)
    a = lo / jnp.where(hi > 0, hi, 1.0)  # in [0, 1]
    big = a > 0.41421356  # tan(pi/8): shift by pi/4
    a = jnp.where(big, (a - 1.0) / (a + 1.0), a)
    a2 = a * a
    poly = (((8.05374449538e-2 * a2 - 1.38776856032e-1) * a2 + 1.99777106478e-1) * a2
            - 3.33329491539e-1)  # fmt: skip
    t = a + a * a2 * poly + jnp.where(big, np.pi / 4, 0.0)
    t = jnp.where(ay > ax, np.pi / 2 - t, t)
    t = jnp.where(x < 0, np.pi - t, t)
    return jnp.where(y < 0, -t, t)


def quat_from_euler(rpy):
    """Unit quaternion ``[..., 4]`` of ZYX Euler angles ``[..., 3]`` (radians)."""
    r, p, y = jnp.moveaxis(0.5 * rpy, -1, 0)
    cr, sr, cp, sp, cy, sy = jnp.cos(r), jnp.sin(r), jnp.cos(p), jnp.sin(p), jnp.cos(y), jnp.sin(y)
    return jnp.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        -1,
    )


# --- rotors and battery ------------------------------------------------------------------------


def thrust_command(u, vbat, scale, p: Params):
    """Steady-state thrust (N) ``[..., 4]`` of PWM ``u`` at ``vbat`` (broadcastable, volts).

    [F15] curve evaluated at the motor voltage ``u * vbat / v_ref``; a PWM of 0 stops the motor.
    """
    c2, c1, c0 = p.thrust_poly
    ue = u * (vbat / p.v_ref)
    f = (c2 * ue + c1) * ue + c0
    return jnp.where(u > 0, f, 0.0) * scale


def motor_update(thrust, thrust_cmd, h, p: Params):
    """Exact first-order lag step (MuJoCo ``filterexact``) of rotor thrust ``[..., 4]``."""
    alpha = 1.0 - np.exp(-h / p.motor_tau)
    return thrust + (thrust_cmd - thrust) * alpha


def rotor_speed(thrust, p: Params):
    """Rotor speed (rad/s) ``[..., 4]`` producing ``thrust`` on the [F15] curves (0 when off)."""
    c2, c1, c0 = p.thrust_poly
    a, b = p.rpm_poly
    on_curve = thrust > c0  # below the curve's start F ~ omega^2: omega = b sqrt(F / c0)
    arg = jnp.where(on_curve, c1 * c1 + 4 * c2 * (thrust - c0), jnp.maximum(thrust, 0.0) / c0)
    root = jnp.sqrt(jnp.maximum(arg, 0.0))  # one square root per rotor for both branches
    return jnp.where(on_curve, a * ((-c1 + root) / (2 * c2)) + b, b * root)


def battery_update(v_oc, thrust, h, cfg: SimConfig):
    """Open-circuit voltage after ``h`` seconds of load and the loaded terminal voltage.

    Linear state of charge between ``battery_v_full`` and ``battery_v_empty`` over the capacity;
    current proportional to total thrust; sag ``R_int * I``. Returns ``(v_oc, vbat)``.
    """
    current = cfg.battery_amps_per_newton * sum_last(thrust)
    if not cfg.battery_enabled:
        return v_oc, v_oc
    dv = (cfg.battery_v_full - cfg.battery_v_empty) / (cfg.battery_capacity_ah * 3600.0)
    v_oc = v_oc - dv * current * h
    return v_oc, v_oc - cfg.battery_r_int * current


# --- rigid body --------------------------------------------------------------------------------
# Written component by component (no ``dot``, no reductions over 3- or 4-long axes): under ``vmap``
# every intermediate is then a ``[B]`` array, so XLA fuses the whole substep into a few loops.


def rotor_wrench(thrust, vel_body, p: Params):
    """Body-frame force and torque ``([..., 3], [..., 3])`` of rotor thrusts ``[..., 4]`` + drag."""
    t = parts(thrust)
    rx, ry = p.rotor_pos[:, 0], p.rotor_pos[:, 1]
    fz = sum_last(thrust)
    torque = jnp.stack([const_dot(ry, t), -const_dot(rx, t), const_dot(p.yaw_coef, t)], -1)
    if not np.any(p.rotor_drag):
        zero = jnp.zeros_like(fz)
        return jnp.stack([zero, zero, fz], -1), torque
    speed = sum_last(rotor_speed(thrust, p))
    vb = parts(vel_body)
    d = p.rotor_drag
    force = [-d[0] * speed * vb[0], -d[1] * speed * vb[1], fz - d[2] * speed * vb[2]]
    return jnp.stack(force, -1), torque


def contact_wrench(pos, rot, vel, omega, cfg: SimConfig, p: Params):
    """Spring-damper floor contact at the four legs: world force ``[..., 3]``, body torque.

    Cheap stand-in for MuJoCo's soft contact (the MJX/C backends use the real one): normal force
    ``k d - c v_z`` (never pulling), viscous friction capped by the Coulomb cone.
    """
    r = [[rot[..., i, j] for j in range(3)] for i in range(3)]
    vs, om = parts(vel), parts(omega)
    force, torque = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    for leg, z in zip(p.leg_pos.astype(float), leg_heights(pos, rot, p), strict=True):
        arm = [om[1] * leg[2] - om[2] * leg[1], om[2] * leg[0] - om[0] * leg[2],
               om[0] * leg[1] - om[1] * leg[0]]  # fmt: skip
        v_pt = [vs[i] + r[i][0] * arm[0] + r[i][1] * arm[1] + r[i][2] * arm[2] for i in range(3)]
        depth = cfg.leg_radius - z
        normal = cfg.contact_stiffness * depth - cfg.contact_damping * v_pt[2]
        normal = jnp.where(depth > 0, jnp.maximum(normal, 0.0), 0.0)
        speed = jnp.sqrt(v_pt[0] * v_pt[0] + v_pt[1] * v_pt[1] + 1e-12)
        c_t = jnp.minimum(1.0, cfg.contact_friction * normal / speed)
        f_w = [-c_t * v_pt[0], -c_t * v_pt[1], normal]
        f_b = [r[0][j] * f_w[0] + r[1][j] * f_w[1] + r[2][j] * f_w[2] for j in range(3)]
        tau = [leg[1] * f_b[2] - leg[2] * f_b[1], leg[2] * f_b[0] - leg[0] * f_b[2],
               leg[0] * f_b[1] - leg[1] * f_b[0]]  # fmt: skip
        force = [a + b for a, b in zip(force, f_w, strict=True)]
        torque = [a + b for a, b in zip(torque, tau, strict=True)]
    return jnp.stack(force, -1), jnp.stack(torque, -1)


def leg_heights(pos, rot, p: Params) -> list:
    """World heights of the four contact points: four arrays ``[...]`` (pos ``[..., 3]``)."""
    row = [rot[..., 2, j] for j in range(3)]
    return [pos[..., 2] + const_dot(leg, row) for leg in p.leg_pos.astype(float)]


def contact_wrench_lazy(pos, quat, vel, omega, cfg: SimConfig, p: Params):
    """:func:`contact_wrench` of the pose ``(pos, quat)``, skipped under ``vmap`` while no leg of
    any world reaches the floor.

    Per world it is :func:`contact_wrench`. Batched, one ``lax.cond`` on "does a leg of any world
    touch" runs the contact model for the whole batch or returns zeros, which is what the model
    gives with no leg touching (``normal = 0`` makes friction 0), so trajectories do not change.
    An airborne batch is most of a flight; the contact model is ~20% of a substep on CPU. Takes
    the quaternion, not the rotation matrix, so the branch operands stay small.
    """

    def full(pos, quat, vel, omega):
        return contact_wrench(pos, quat_to_mat(quat), vel, omega, cfg, p)

    @jax.custom_batching.custom_vmap
    def wrench(pos, quat, vel, omega):
        return full(pos, quat, vel, omega)

    @wrench.def_vmap
    def _batched(axis_size, in_batched, *args):
        args = [x if b else jnp.broadcast_to(x, (axis_size, *x.shape))
                for x, b in zip(args, in_batched, strict=True)]  # fmt: skip
        lowest = functools.reduce(jnp.minimum, leg_heights(args[0], quat_to_mat(args[1]), p))
        zeros = jnp.zeros((axis_size, 3), args[0].dtype)
        touch = jnp.any(lowest < cfg.leg_radius)  # the same test as ``depth > 0`` per leg
        out = jax.lax.cond(touch, lambda a: jax.vmap(full)(*a), lambda a: (zeros, zeros), args)
        return out, (True, True)

    return wrench(pos, quat, vel, omega)


def rigid_step(pos, quat, vel, omega, force_world, torque_body, h, p: Params):
    """Semi-implicit Euler step of the free body (Newton + Euler's equations with full inertia).

    Returns ``(pos, quat, vel, omega, acc_world)``; ``acc_world`` excludes nothing (gravity and
    contact included), so the accelerometer's specific force is ``R^T (acc_world - g)``.
    """
    acc = force_world / p.mass + np.array([0.0, 0.0, -p.gravity], np.float32)
    w = parts(omega)
    iw = [const_dot(row, w) for row in p.inertia.astype(float)]
    gyro = [w[1] * iw[2] - w[2] * iw[1], w[2] * iw[0] - w[0] * iw[2], w[0] * iw[1] - w[1] * iw[0]]
    net = [t - g for t, g in zip(parts(torque_body), gyro, strict=True)]
    domega = jnp.stack([const_dot(row, net) for row in p.inertia_inv.astype(float)], -1)
    vel = vel + h * acc
    omega = omega + h * domega
    pos = pos + h * vel
    quat = quat_integrate(quat, omega, h)
    return pos, quat, vel, omega, acc


def mat_vec(rot, v):
    """``rot v`` for ``rot [..., 3, 3]`` and ``v [..., 3]``, written out."""
    vs = parts(v)
    return jnp.stack([sum(rot[..., i, j] * vs[j] for j in range(3)) for i in range(3)], -1)


def mat_t_vec(rot, v):
    """``rot^T v`` for ``rot [..., 3, 3]`` and ``v [..., 3]``, written out."""
    vs = parts(v)
    return jnp.stack([sum(rot[..., i, j] * vs[i] for i in range(3)) for j in range(3)], -1)


# --- components --------------------------------------------------------------------------------


def parts(x):
    """The last axis of ``x [..., n]`` as a list of ``n`` arrays ``[...]``."""
    return [x[..., i] for i in range(x.shape[-1])]


def sum_last(x):
    """Sum over the (short) last axis as explicit adds (fuses where ``jnp.sum`` would not)."""
    return sum(parts(x)[1:], parts(x)[0])


def const_dot(coefs, xs):
    """``sum_i coefs[i] * xs[i]`` for Python/numpy constants ``coefs``, skipping zeros."""
    terms = [float(c) * x for c, x in zip(coefs, xs, strict=True) if float(c) != 0.0]
    return sum(terms[1:], terms[0]) if terms else 0.0 * xs[0]
