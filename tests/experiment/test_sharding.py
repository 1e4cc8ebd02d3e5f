"""Batched flights spread over several devices give the same flights as on one device.

Runs in a subprocess with 4 virtual CPU devices (``--xla_force_host_platform_device_count``), the
same mechanism a multi-GPU host uses with real devices. Equal results alone would also hold if
every flight ran on one device, so the script also records, for every chunk the flights return,
over how many devices its arrays lie and how many flights each device holds.
"""

from __future__ import annotations

import os
import subprocess
import sys

from mbrl_jax.experiment.sharding import batch_mesh, usable_devices
from tests.conftest import xla_flags

SCRIPT = r"""
import jax, numpy as np
from mbrl_jax.experiment.flights import fly, mpc_flight_policy
from mbrl_jax.models.dynamics import DynamicsSpec, Normalizer, make_dynamics
from mbrl_jax.planning.config import RandomShooterConfig
from mbrl_jax.planning.controller import make_policy
from sim.config import SimConfig
from sim.episode import TakeoffProfile, takeoff_schedule
from sim.fast_env import make_env
from sim.pwm import hover_pwm

assert len(jax.devices()) == 4, jax.devices()

# every chunk of a flight goes through jax.device_get: record where its arrays were computed
placed = []
_device_get = jax.device_get
def spy(tree):
    for leaf in jax.tree.leaves(tree):
        if isinstance(leaf, jax.Array) and leaf.ndim >= 2 and leaf.shape[1] == 8:
            shards = leaf.addressable_shards
            placed.append((len({s.device for s in shards}), max(s.data.shape[1] for s in shards)))
    return _device_get(tree)
jax.device_get = spy

cfg = SimConfig(max_time_s=0.6)
env = make_env(cfg, 50.0)
model = make_dynamics(DynamicsSpec(num_members=2, hidden=(16, 16)))
params = model.init(jax.random.key(0))
o = np.ones
norm = Normalizer(o(9) * 0, o(9) * 10, o(4) * 30000, o(4) * 42000, o(9) * 0, o(9))
policy = make_policy(model, params, norm, RandomShooterConfig(num_samples=32, horizon=4))
fp = mpc_flight_policy(policy)
ramp = takeoff_schedule(TakeoffProfile(), hover_pwm(cfg), 50.0)
runs = {}
where = {}
for name, devs in (("one", jax.devices()[:1]), ("four", None)):
    placed.clear()
    traj = fly(env, fp, policy.init(8, params, norm), jax.random.key(3), 8, 30, ramp, chunk=10,
               devices=devs)
    runs[name], where[name] = traj, sorted(set(placed))
print("PLACED", where)
assert where["one"] == [(1, 8)], where  # [T, B=8, ...] chunks: one device, all 8 flights
assert where["four"] == [(4, 2)], where  # four devices, 2 flights each
a, b = runs["one"], runs["four"]
# obs are fp16-quantised (the log block): one rounding apart where float sums reassociate
np.testing.assert_allclose(np.asarray(a.obs), np.asarray(b.obs), rtol=2e-3, atol=1e-4)
np.testing.assert_array_equal(np.asarray(a.actions), np.asarray(b.actions))
np.testing.assert_array_equal(np.asarray(a.reason), np.asarray(b.reason))
print("SHARDED_OK", np.asarray(a.num_steps).tolist())
"""


def test_usable_devices_divide_the_batch():
    import jax

    devs = jax.devices()
    assert len(usable_devices(6, devs * 4)) in (1, 2, 3, 6)
    assert len(usable_devices(7, devs * 4)) == 1
    assert batch_mesh(5, devs[:1]) is None


def test_flights_sharded_over_four_devices_match_one_device():
    env = {
        **os.environ,
        "JAX_PLATFORMS": "cpu",
        "XLA_FLAGS": xla_flags("--xla_force_host_platform_device_count=4"),
    }
    p = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=300
    )
    assert "SHARDED_OK" in p.stdout, p.stdout[-2000:] + p.stderr[-4000:]
