"""The PWM module: the firmware's rule worked out by hand, numpy and JAX agreeing, the sampler."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim import pwm
from sim.config import SimConfig


def test_quantize_is_the_firmware_high_byte():
    # motors.c: compare = u >> 8 for a uint16 u; so every u in 0..65535 applies (u >> 8) << 8
    u = np.arange(65536)
    np.testing.assert_array_equal(pwm.quantize(u), (u >> 8) << 8)
    np.testing.assert_array_equal(pwm.quantize(u.astype(np.float64)), (u >> 8) << 8)
    # off the domain: to its ends; NaN stays NaN (the safety layer stops on it)
    q = pwm.quantize([-3.0, 255.9, 256.0, 65535.0, 70000.0, math.inf, -math.inf, math.nan])
    np.testing.assert_array_equal(q, [0, 0, 256, 65280, 65280, 65280, 0, math.nan])
    # inside bounds: floored, then to the nearest grid point inside
    np.testing.assert_array_equal(
        pwm.quantize(np.array([19000.0, 20224.0, 36300.0, 70000.0]), 20000, 60000),
        [20224.0, 20224.0, 36096.0, 59904.0],
    )
    assert pwm.grid_bounds(20000, 65535) == (79, 255) and pwm.grid_bounds() == (0, 255)
    assert pwm.grid_bounds(0, 65535, step=1) == (0, 65535)
    with pytest.raises(ValueError, match="no PWM on the 256 grid"):
        pwm.grid_bounds(36100, 36300)


def test_quantize_same_under_jit_numpy_and_jax():
    x = jax.random.uniform(jax.random.key(0), (20000,), minval=-2000.0, maxval=70000.0)
    q = jax.jit(pwm.quantize)(x)
    assert isinstance(q, jax.Array) and q.dtype == jnp.float32
    np.testing.assert_array_equal(q, pwm.quantize(np.asarray(x)))
    np.testing.assert_array_equal(q, np.floor(np.clip(np.asarray(x), 0, 65535) / 256) * 256)
    # a coarser or finer timer (SimConfig.pwm_bits): the same rule on its own grid
    np.testing.assert_array_equal(
        pwm.quantize(np.array([1000.7, 70000.0]), step=1.0), [1000, 65535]
    )
    np.testing.assert_array_equal(pwm.quantize(np.array([1000.0]), step=1024), [0])


def test_sampling_box_worked_by_hand():
    # [36334 - 5000, 36334 + 5000] = [31334, 41334]: grid points 123*256=31488 .. 161*256=41216
    lo, hi = pwm.sampling_box(np.array([36334.0, 100.0, 65000.0, 36334.0]), 5000.0)
    np.testing.assert_array_equal(lo, [123, 0, 235, 123])
    np.testing.assert_array_equal(hi, [161, 19, 255, 161])
    # a box with no grid point inside collapses to one point; bounds cut the box
    lo, hi = pwm.sampling_box(np.array([36400.0]), 10.0)
    assert lo[0] == hi[0] == 143  # 36400 +- 10 holds no multiple of 256: ceil wins
    lo, hi = pwm.sampling_box(np.array([22000.0]), 5000.0, pwm_min=20000.0)
    assert (lo[0], hi[0]) == (79, 105)


def test_sample_uniform_on_the_box_grid_points():
    p_eq = jnp.array([36334.0, 36847.0, 39682.0, 33483.0])
    a = np.asarray(pwm.sample(jax.random.key(0), jnp.tile(p_eq, (4000, 1)), 5000.0))
    assert a.dtype == np.float32 and a.shape == (4000, 4)
    assert np.all(a % 256 == 0) and np.all(np.abs(a - np.asarray(p_eq)) <= 5000.0)
    lo, hi = pwm.sampling_box(np.asarray(p_eq, np.float64), 5000.0)
    for j in range(4):  # every grid point of each box appears, about equally often
        values, counts = np.unique(a[:, j], return_counts=True)
        np.testing.assert_array_equal(values, np.arange(lo[j], hi[j] + 1) * 256)
        assert counts.min() > 0.5 * counts.mean()
    # the same draws as jax.random.randint on the box's indices (the paper's sampler)
    k = jax.random.randint(
        jax.random.key(0), (4000, 4), lo.astype(np.int32), hi.astype(np.int32) + 1
    )
    np.testing.assert_array_equal(a, np.asarray(k) * 256.0)
    # a shape of its own (candidates), and a box cut by the bounds stays inside them
    c = np.asarray(pwm.sample(jax.random.key(1), p_eq, 30000.0, (5000, 4), 20000.0, 60000.0))
    assert c.shape == (5000, 4) and c.min() == 20224.0 and c.max() == 59904.0
    edge = np.asarray(pwm.sample(jax.random.key(1), jnp.full((500, 4), 64000.0), 5000.0))
    assert edge.max() == 65280.0


def test_hover_pwm_per_motor():
    # REFERENCE.md: F = 2.130295e-11 u^2 + 1.032633e-6 u + 5.484560e-4, hover at 27 g ~ 36,344
    a, b, c = 2.130295e-11, 1.032633e-6, 5.484560e-4 - 0.027 * 9.81 / 4
    analytic = (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)
    u = pwm.hover_pwm(SimConfig())
    assert u.shape == (4,) and u.dtype == np.float32
    np.testing.assert_allclose(u, analytic, rtol=1e-6)
    weak = pwm.hover_pwm(SimConfig(thrust_scale=[1.0, 0.9, 1.0, 1.0]))
    assert weak[1] > u[1] and weak[0] == u[0]
    assert np.all(pwm.hover_pwm(SimConfig(), vbat=3.5) > u)  # a lower battery needs more PWM
