"""``benchmarks/model_error.flow_skill``: the optical flow's and the drift speed's errors."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.model_error import flow_skill

K = 4.883  # counts a frame per rad/s (cost.flow_counts_per_rad)
FK, HK = (10, 11), 9  # [9 logged dims, zrange, flow_x, flow_y]


def _truth(rng, w=400, t=12):
    x = np.zeros((w, 1, t, 12))
    x[..., 0:2] = rng.normal(0.0, 20.0, (w, 1, t, 2))  # gyro wx, wy (deg/s)
    x[..., HK] = 0.5
    x[..., 10:12] = np.round(rng.normal(0.0, 5.0, (w, 1, t, 2)))
    return x


def test_a_perfect_prediction_has_no_error_and_a_blind_one_the_truths_spread():
    rng = np.random.default_rng(0)
    true = _truth(rng)
    perfect = flow_skill(np.repeat(true, 3, axis=1), true, FK, HK, K)
    assert perfect["flow_rmse_1"] == perfect["v_rmse_T"] == 0.0
    assert perfect["flow_true_std_T"] == pytest.approx(5.0, rel=0.05)
    blind = np.repeat(true, 3, axis=1)
    blind[..., list(FK)] = 0.0  # no flow predicted: only the rotation part of the speed is right
    b = flow_skill(blind, true, FK, HK, K)
    assert b["flow_rmse_T"] == pytest.approx(b["flow_true_std_T"], rel=0.05)
    # the speed error is the flow's, in m/s: 0.5 m x (5 counts / K)
    assert b["v_rmse_T"] == pytest.approx(0.5 * 5.0 / K, rel=0.06)


def test_the_speed_takes_the_bodys_rotation_out():
    rng = np.random.default_rng(1)
    true = _truth(rng)
    # flow that is exactly the rotation seen (wy on x with -K, wx on y with +K): no drift
    rad = np.pi / 180.0
    true[..., 10] = -K * rad * true[..., 1]
    true[..., 11] = K * rad * true[..., 0]
    r = flow_skill(np.repeat(true, 2, axis=1), true, FK, HK, K)
    assert r["v_true_std_T"] < 1e-9 and r["flow_true_std_T"] > 1.0
