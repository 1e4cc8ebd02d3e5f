"""The motor PWM of a Crazyflie 2.x: its grid, the rule that snaps a PWM to it, hover, random PWMs.

A motor command is a 16-bit PWM ``u`` in ``0..65535``, but the brushed motors' timers count 8
bits: the firmware writes the compare register with the high byte, ``u >> 8``
(crazyflie-firmware 2026.08, ``src/drivers/src/motors.c`` ``motorsConv16ToBits`` with
``MOTORS_PWM_BITS = 8`` in ``src/drivers/interface/motors.h``; Lambert et al. 2019: "only the
high byte is used"). So a commanded PWM acts as ``floor(u / 256) * 256``, one of the 256 points
of the grid. :func:`quantize` is that rule and the only one in the project: the simulator's
actuators, the flight runner, the takeoff ramp, the planners' returned action and the radio
packet's high byte (which the project's firmware app applies as ``hi << 8``) all call it, so a
PWM a controller outputs is applied the same way in simulation and on the robot.

:func:`quantize` and :func:`sampling_box` take numpy or JAX arrays (traced ones too) and return
the same kind: they compute with the array's own namespace (the array API's
``__array_namespace__``), so the host side (the radio packets, the simulated Crazyflie's server)
imports this module without JAX. Only :func:`sample` draws with JAX.
"""

from __future__ import annotations

import numpy as np

from sim.config import SimConfig, hover_thrust, pwm_for_thrust

PWM_MAX = 65535  # largest 16-bit PWM
PWM_GRID = 256  # the step of the PWMs the motors apply (only the high byte is effective)
PWM_GRID_MAX = 65280  # 255 * 256, the largest PWM on the grid


def _namespace(x):
    """The array module of ``x`` (``numpy`` or ``jax.numpy``); numpy for anything else."""
    return x.__array_namespace__() if hasattr(x, "__array_namespace__") else np


def grid_bounds(
    pwm_min: float = 0.0, pwm_max: float = PWM_MAX, step: float = PWM_GRID
) -> tuple[int, int]:
    """Smallest and largest grid index ``k`` (PWM ``step * k``) inside ``[pwm_min, pwm_max]``.

    Both bounds are also kept inside the PWM domain ``0..65535``. Raises ``ValueError`` when no
    grid point lies inside.
    """
    step = int(step)
    lo = max(-(-int(round(pwm_min)) // step), 0)
    hi = min(int(pwm_max) // step, PWM_MAX // step)
    if lo > hi:
        raise ValueError(f"no PWM on the {step} grid inside [{pwm_min}, {pwm_max}]")
    return lo, hi


def quantize(pwm, pwm_min: float = 0.0, pwm_max: float = PWM_MAX, step: float = PWM_GRID):
    """``[...]`` PWMs as the firmware applies them: floored to the grid (the high byte).

    Values outside ``[pwm_min, pwm_max]`` go to the nearest grid point inside (by default the
    whole PWM domain: below 0 gives 0, above 65279 gives 65280); NaN stays NaN.

    Args:
      pwm: numpy or JAX array (or anything ``np.asarray`` takes, then float64).
      pwm_min / pwm_max: the range the result must lie in (e.g. a planner's safe range).
      step: grid step, ``2 ** (16 - bits)`` for a timer of ``bits`` bits (256 on a Crazyflie).

    Returns:
      the same shape and array type (and dtype) as ``pwm``, every value a multiple of ``step``.
    """
    lo, hi = grid_bounds(pwm_min, pwm_max, step)
    if not hasattr(pwm, "__array_namespace__"):
        pwm = np.asarray(pwm, np.float64)
    xp = _namespace(pwm)
    return xp.floor(xp.clip(pwm, lo * step, hi * step) / step) * step


def sampling_box(
    p_eq, sigma, pwm_min: float = 0.0, pwm_max: float = PWM_MAX, step: float = PWM_GRID
) -> tuple:
    """Inclusive grid indices ``(k_lo, k_hi)``, each ``p_eq``'s shape, of the paper's sampling box.

    The box of motor ``j`` is ``[p_eq_j - sigma, p_eq_j + sigma]`` intersected with
    ``[pwm_min, pwm_max]``; its grid points are ``step * k`` for ``k_lo <= k <= k_hi`` (a box
    with no grid point inside collapses to the nearest one, ``k_lo == k_hi``). Indices come back
    as floats of ``p_eq``'s array type.
    """
    lo, hi = grid_bounds(pwm_min, pwm_max, step)
    xp = _namespace(p_eq)
    k_lo = xp.clip(xp.ceil((p_eq - sigma) / step), lo, hi)
    k_hi = xp.clip(xp.floor((p_eq + sigma) / step), lo, hi)
    return k_lo, xp.maximum(k_hi, k_lo)


def sample(
    key,
    p_eq,
    sigma: float,
    shape: tuple[int, ...] | None = None,
    pwm_min: float = 0.0,
    pwm_max: float = PWM_MAX,
    step: float = PWM_GRID,
):
    """Random PWMs, each uniform over the grid points of its motor's :func:`sampling_box`.

    The paper's random actions and random-shooter candidates (Lambert et al. 2019, sec. V).

    Args:
      key: JAX PRNG key.
      p_eq: ``[..., A]`` box centres (broadcast against ``shape``). sigma: box half-width.
      shape: of the result (default ``p_eq``'s), e.g. ``(N, A)`` candidates.

    Returns:
      ``shape`` float32 JAX array of PWMs on the grid.
    """
    import jax  # here, not at the top: the host side imports this module without JAX
    import jax.numpy as jnp

    p_eq = jnp.asarray(p_eq, jnp.float32)
    k_lo, k_hi = sampling_box(p_eq, sigma, pwm_min, pwm_max, step)
    shape = p_eq.shape if shape is None else tuple(shape)
    k = jax.random.randint(key, shape, k_lo.astype(jnp.int32), k_hi.astype(jnp.int32) + 1)
    return (k * int(step)).astype(jnp.float32)


def hover_pwm(cfg: SimConfig, vbat: float | None = None) -> np.ndarray:
    """``[4]`` float32 per-motor PWM at which the motors carry the body's weight (off the grid).

    The inverse of the [F15] thrust curve at ``vbat`` (default the curve's reference voltage),
    honouring each motor's ``thrust_scale``: 36,344 for the default 27 g Crazyflie.
    """
    f = hover_thrust(cfg)
    return np.array([pwm_for_thrust(cfg, f / s, vbat) for s in cfg.thrust_scale], np.float32)
