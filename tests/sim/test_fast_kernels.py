"""Fast-backend parts: noise hash and normals, sincos/atan2, lazy contact, estimator phase."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.extend.random import threefry_2x32

from sim import dynamics as dyn
from sim.c_env import CrazyflieC
from sim.config import SimConfig, hover_thrust
from sim.fast_env import make_env
from sim.pwm import hover_pwm
from sim.sensors import normals_from_words, random_pairs, threefry2x32
from tests.sim.conftest import clean_cfg, in_air, rollout


def test_threefry_is_jax_threefry_bit_for_bit():
    key = jax.random.key_data(jax.random.key(1234))
    count = jnp.arange(64, dtype=jnp.uint32) * 7919
    ref = np.asarray(threefry_2x32(key, count))
    y0, y1 = jax.jit(threefry2x32)(key[0], key[1], count[:32], count[32:])
    np.testing.assert_array_equal(np.concatenate([y0, y1]), ref)


def test_normals_are_standard_and_independent():
    words = jax.vmap(lambda c: random_pairs(jax.random.key(5), c, jnp.arange(2000)))(
        jnp.arange(200)
    )
    z0, z1 = (np.asarray(z).ravel() for z in normals_from_words(*words))
    z = np.concatenate([z0, z1])  # 800k normals
    assert abs(z.mean()) < 0.005 and abs(z.std() - 1) < 0.005
    assert abs(np.mean(z**4) - 3) < 0.05  # Gaussian kurtosis
    assert abs(np.mean(np.abs(z) > 1.96) - 0.05) < 0.002
    assert abs(np.corrcoef(z0, z1)[0, 1]) < 0.005  # the two normals of a pair
    assert abs(np.corrcoef(z0[:-1], z0[1:])[0, 1]) < 0.005  # consecutive counters
    # other keys and counters give other words
    a = np.asarray(random_pairs(jax.random.key(5), 3, jnp.arange(8))[0])
    b = np.asarray(random_pairs(jax.random.key(6), 3, jnp.arange(8))[0])
    c = np.asarray(random_pairs(jax.random.key(5), 4, jnp.arange(8))[0])
    assert len({a.tobytes(), b.tobytes(), c.tobytes()}) == 3


def test_sincos_and_atan2_match_numpy():
    x = np.linspace(-60.0, 60.0, 400_001, dtype=np.float32)
    s, c = jax.jit(dyn.sincos)(x)
    np.testing.assert_allclose(s, np.sin(x.astype(np.float64)), atol=3e-7)
    np.testing.assert_allclose(c, np.cos(x.astype(np.float64)), atol=3e-7)
    rng = np.random.default_rng(0)
    y, x = rng.normal(size=(2, 200_000)).astype(np.float32)
    edges = np.array([[0, 0], [1, 0], [-1, 0], [0, -1], [0, 1], [1, 1], [-1, -1], [2, -2]])
    y, x = np.concatenate([y, edges[:, 0]]), np.concatenate([x, edges[:, 1]])
    got = np.asarray(jax.jit(dyn.atan2)(y.astype(np.float32), x.astype(np.float32)))
    np.testing.assert_allclose(got, np.arctan2(y, x), atol=5e-7)
    q = rng.normal(size=(10_000, 4)).astype(np.float32)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, a, b, d = q.T
    pitch = np.arcsin(np.clip(2 * (w * b - d * a), -1, 1))
    np.testing.assert_allclose(np.asarray(dyn.euler_from_quat(q))[:, 1], pitch, atol=2e-6)


def test_lazy_contact_equals_full_contact_under_vmap():
    cfg, p = SimConfig(), dyn.make_params(SimConfig())
    rng = np.random.default_rng(1)
    n = 64
    quat = rng.normal(size=(n, 4)).astype(np.float32) * [1, 0.05, 0.05, 0.3]
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    vel, omega = rng.normal(size=(2, n, 3)).astype(np.float32) * 0.3
    pos = np.zeros((n, 3), np.float32)
    pos[:, 2] = rng.uniform(0.01, 0.02, n)  # a few legs touch, most do not

    def both(pos):
        rot = jax.vmap(dyn.quat_to_mat)(quat)
        full = jax.vmap(lambda *a: dyn.contact_wrench(*a, cfg, p))(pos, rot, vel, omega)
        lazy = jax.vmap(lambda *a: dyn.contact_wrench_lazy(*a, cfg, p))(pos, quat, vel, omega)
        return full, lazy

    for z_shift in (1.0, 0.0):  # all airborne (the skipped branch); a mixed batch
        full, lazy = jax.jit(both)(pos + np.float32([0, 0, z_shift]))
        for a, b in zip(full, lazy, strict=True):  # same math, compiled apart: ulps
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-6, atol=1e-9)
        touching = np.any(np.asarray(full[0]) != 0)
        assert touching == (z_shift == 0.0)
    # nested vmap (e.g. seeds x worlds) and the unbatched call agree with the plain model
    nested = jax.vmap(jax.vmap(lambda *a: dyn.contact_wrench_lazy(*a, cfg, p)))(
        *(jnp.reshape(x, (8, 8, -1)) for x in (pos, quat, vel, omega))
    )
    np.testing.assert_allclose(np.asarray(nested[0]).reshape(n, 3), full[0], rtol=1e-6, atol=1e-9)
    one = dyn.contact_wrench_lazy(pos[0], quat[0], vel[0], omega[0], cfg, p)
    ref = dyn.contact_wrench(pos[0], dyn.quat_to_mat(quat[0]), vel[0], omega[0], cfg, p)
    np.testing.assert_allclose(np.asarray(one[1]), np.asarray(ref[1]), rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("hz", [100, 250])
def test_estimator_phase_when_control_does_not_align(hz):
    # 500 Hz physics, 250 Hz estimator: at 100 Hz a control step has 5 substeps, so the Mahony
    # phase alternates between steps; the C backend keeps one global phase. Noise off.
    cfg = clean_cfg(estimator_init_error_deg=5.0, init_attitude_deg=2.0)
    env = make_env(cfg, hz)
    s0 = in_air(env.reset(jax.random.key(4)), thrust=hover_thrust(cfg))
    seq = np.tile(hover_pwm(cfg), (12, 1)).astype(np.float32)
    fast = jax.jit(lambda s: rollout(env, s, jnp.asarray(seq)))(s0)
    cf = CrazyflieC(cfg, seed=0)
    cf.set_body(np.asarray(s0.pos), np.asarray(s0.quat), thrust=hover_thrust(cfg))
    cf._v_oc, cf._sens = float(s0.v_oc), s0.sensor
    obs = []
    for u in seq:
        cf.set_pwm(u)
        cf.advance(1.0 / hz)
        obs.append(cf.observe()[0])
    np.testing.assert_allclose(np.array(obs), np.asarray(fast.obs), atol=2e-3)
