"""Probabilistic ensemble: NLL against the closed form, soft bounds, the vmapped member axis."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbrl_jax.models.ensemble import (
    EnsembleSpec,
    GaussianMLP,
    ensemble_loss,
    gaussian_nll,
    make_ensemble,
    member_weights,
    soft_clamp_logvar,
)

SPEC = EnsembleSpec(in_dim=7, out_dim=3, num_members=3, hidden=(16, 16))


def _closed_form_nll(mean, var, y):
    """-log N(y; mean, var) = log(2π)/2 + log(var)/2 + (y - mean)² / (2 var), in float64."""
    mean, var, y = (np.asarray(v, np.float64) for v in (mean, var, y))
    return 0.5 * math.log(2 * math.pi) + 0.5 * np.log(var) + (y - mean) ** 2 / (2 * var)


def test_gaussian_nll_equals_closed_form():
    rng = np.random.default_rng(0)
    mean = rng.normal(size=(4, 50, 3)).astype(np.float32)
    logvar = rng.uniform(-6, 3, size=(4, 50, 3)).astype(np.float32)
    y = rng.normal(scale=2, size=(4, 50, 3)).astype(np.float32)
    got = np.asarray(jax.jit(gaussian_nll)(mean, logvar, y), np.float64)
    want = _closed_form_nll(mean, np.exp(logvar.astype(np.float64)), y) - 0.5 * math.log(
        2 * math.pi
    )
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_ensemble_loss_equals_closed_form_with_weights():
    ens = make_ensemble(SPEC)
    params = jax.jit(ens.init)(jax.random.key(0))
    rng = np.random.default_rng(1)
    x = rng.normal(size=(3, 20, 7)).astype(np.float32)
    y = rng.normal(size=(3, 20, 3)).astype(np.float32)
    w = (rng.random((3, 20)) > 0.3).astype(np.float32)
    loss_fn = jax.jit(lambda p, x, y, w: ensemble_loss(ens, p, x, y, w, 0.01))
    loss, aux = loss_fn(params, x, y, w)
    mean, logvar = jax.jit(ens.apply)(params, x)
    per_row = _closed_form_nll(mean, np.exp(np.asarray(logvar, np.float64)), y).sum(-1)
    per_row -= 3 * 0.5 * math.log(2 * math.pi)
    nll = (per_row * w).sum() / w.sum()
    penalty = 0.01 * (np.sum(params["max_logvar"]) - np.sum(params["min_logvar"]))
    np.testing.assert_allclose(float(aux["nll"]), nll, rtol=1e-5)
    np.testing.assert_allclose(float(loss), nll + penalty, rtol=1e-5)
    mse = ((np.asarray(mean) - y) ** 2).mean(-1)
    np.testing.assert_allclose(float(aux["mse"]), (mse * w).sum() / w.sum(), rtol=1e-5)
    # zero-weight rows do not matter: the loss equals the loss on the rest with any values there
    y2 = np.where(w[..., None] > 0, y, 1e3).astype(np.float32)
    loss2, _ = loss_fn(params, x, y2, w)
    np.testing.assert_allclose(float(loss2), float(loss), rtol=1e-6)


def test_soft_clamp_stays_inside_bounds_and_is_near_identity_inside():
    raw = jnp.linspace(-50, 50, 1001)
    lv = soft_clamp_logvar(raw, jnp.float32(0.5), jnp.float32(-10.0))
    # the two soft clamps of PETS may overshoot the upper bound by softplus(min - max) ~ 3e-5
    assert float(lv.max()) < 0.5 + 1e-4 and float(lv.min()) >= -10.0
    assert float(lv.max()) > 0.49 and float(lv.min()) < -9.99
    assert np.all(np.diff(np.asarray(lv)) >= 0)
    mid = soft_clamp_logvar(jnp.float32(-4.0), jnp.float32(0.5), jnp.float32(-10.0))
    assert abs(float(mid) + 4.0) < 0.02


def test_members_are_a_vmapped_axis_of_independent_mlps():
    ens = make_ensemble(SPEC)
    params = ens.init(jax.random.key(0))
    k = params["net"]["params"]["hidden_0"]["kernel"]
    assert k.shape == (3, 7, 16)
    assert not np.allclose(k[0], k[1])  # members differ at init
    assert params["max_logvar"].shape == (3,) and params["min_logvar"].shape == (3,)
    x = np.random.default_rng(2).normal(size=(5, 7)).astype(np.float32)
    mean, logvar = ens.apply(params, x)  # the same batch for every member
    assert mean.shape == logvar.shape == (3, 5, 3)
    mean3, logvar3 = ens.apply(params, np.broadcast_to(x, (3, 5, 7)))
    np.testing.assert_allclose(mean, mean3, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(logvar, logvar3, rtol=1e-5, atol=1e-6)
    module = GaussianMLP(hidden=(16, 16), out_dim=3, activation="swish")
    for e in range(3):
        p_e = jax.tree.map(lambda leaf, e=e: leaf[e], params["net"])
        m_e, _ = module.apply(p_e, x)
        np.testing.assert_allclose(mean[e], m_e, rtol=1e-5, atol=1e-6)


def test_member_weights_reproduce_apply():
    ens = make_ensemble(SPEC)
    params = ens.init(jax.random.key(3))
    layers = member_weights(params)
    assert [w.shape for w, _ in layers] == [(3, 7, 16), (3, 16, 16), (3, 16, 6)]
    x = np.random.default_rng(4).normal(size=(3, 5, 7)).astype(np.float32)
    h = jnp.asarray(x)
    for i, (w, b) in enumerate(layers):
        h = jnp.einsum("emd,edo->emo", h, w) + b[:, None]
        if i < len(layers) - 1:
            h = jax.nn.swish(h)
    mean, logvar = ens.apply(params, x)
    np.testing.assert_allclose(h[..., :3], mean, rtol=1e-5, atol=1e-5)
    lv = soft_clamp_logvar(h[..., 3:], params["max_logvar"], params["min_logvar"])
    np.testing.assert_allclose(lv, logvar, rtol=1e-5, atol=1e-5)


def test_spec_validation():
    with pytest.raises(ValueError, match="unknown activation 'gelu'"):
        EnsembleSpec(in_dim=2, out_dim=1, activation="gelu")
    with pytest.raises(ValueError, match="num_members"):
        EnsembleSpec(in_dim=2, out_dim=1, num_members=0)
