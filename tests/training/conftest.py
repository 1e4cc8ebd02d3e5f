"""Shared data for the training tests: a damped pendulum and synthetic 9-dim flights."""

import numpy as np
import pytest

from mbrl_jax.data import dataset as D
from mbrl_jax.data.history import Stacked

PEND_DT = 0.05  # s, one control step


def pendulum_step(x, u, dt=PEND_DT, substeps=4):
    """Damped, driven pendulum θ'' = -g/l sin θ - c θ' + b u, RK4; ``x [..., 2] = (θ, θ')``."""

    def f(x):
        th, om = x[..., 0], x[..., 1]
        return np.stack([om, -9.81 * np.sin(th) - 0.3 * om + 4.0 * u], -1)

    h = dt / substeps
    for _ in range(substeps):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def pendulum_data(flights, steps, seed):
    """Stacked (history 1) transitions under uniform random torques in [-1, 1]."""
    rng = np.random.default_rng(seed)
    x = np.stack([rng.uniform(-2, 2, flights), rng.uniform(-2, 2, flights)], -1)
    s, a, ns = [], [], []
    for _ in range(steps):
        u = rng.uniform(-1, 1, flights)
        xn = pendulum_step(x, u)
        s.append(x)
        a.append(u[:, None])
        ns.append(xn)
        x = xn
    s = np.stack(s, 1).reshape(-1, 2)
    a = np.stack(a, 1).reshape(-1, 1)
    ns = np.stack(ns, 1).reshape(-1, 2)
    f32 = lambda v: v.astype(np.float32)
    return Stacked(f32(s[:, None]), f32(a[:, None]), f32(ns), np.arange(len(s)))


def synthetic_flights(num_flights, steps, seed=0):
    """9-dim flights of a stable linear system driven by PWMs on the 256 grid (no pruning hits),
    logged at 50 Hz (the timestamps give the rate-dependent pruning rules their rate)."""
    rng = np.random.default_rng(seed)
    a_mat = 0.9 * np.eye(9) + 0.01 * rng.normal(size=(9, 9))
    b_mat = 0.5 * rng.normal(size=(4, 9))
    rows = {k: [] for k in ("s", "a", "ns", "f", "t")}
    for fl in range(num_flights):
        s = rng.normal(size=9)
        for k in range(steps):
            pwm = 256.0 * rng.integers(120, 170, size=4)
            u = (pwm - 36000.0) / 3000.0
            ns = s @ a_mat + u @ b_mat + 0.01 * rng.normal(size=9)
            rows["s"].append(s)
            rows["a"].append(pwm)
            rows["ns"].append(ns)
            rows["f"].append(fl)
            rows["t"].append(k / 50.0)
            s = ns
    return D.make_dataset(rows["s"], rows["a"], rows["ns"], rows["f"], timestamps=rows["t"])


@pytest.fixture(scope="session")
def pendulum_train():
    return pendulum_data(flights=40, steps=50, seed=0)


@pytest.fixture(scope="session")
def pendulum_test():
    return pendulum_data(flights=20, steps=50, seed=1)
