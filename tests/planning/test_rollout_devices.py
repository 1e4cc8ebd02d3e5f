"""A plan's candidates split over devices (``PlannerConfig.devices``) score as on one device.

The split runs in a subprocess with 2 virtual CPU devices (:func:`use_cpu_devices`, the way the
benchmark gives each core its own device); chunking is checked in process.
"""

from __future__ import annotations

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbrl_jax.planning.config import CostConfig, RandomShooterConfig
from mbrl_jax.planning.costs import make_cost
from mbrl_jax.planning.rollout import ModelProblem, make_rollout
from tests.conftest import xla_flags
from tests.planning.conftest import build, history

SCRIPT = r"""
import dataclasses
import jax
from mbrl_jax.experiment.sharding import use_cpu_devices
use_cpu_devices(2)
import jax.numpy as jnp, numpy as np
from mbrl_jax.planning.base import batch_planner
from mbrl_jax.planning.config import CostConfig, RandomShooterConfig
from mbrl_jax.planning.registry import make_model_planner
from mbrl_jax.planning.rollout import ModelProblem
from tests.planning.conftest import build, history

assert jax.local_device_count() == 2, jax.devices()
use_cpu_devices(2)  # same count again: a no-op
try:
    use_cpu_devices(3)
    raise SystemExit("use_cpu_devices(3) after start did not raise")
except RuntimeError as e:
    assert "before JAX starts" in str(e), e

model, params, norm = build(seed=0)
states, past = history(model.spec)
problem = ModelProblem(params, norm, states, past)
key = jax.random.key(7)
cand = 30000.0 + 12000.0 * jax.random.uniform(jax.random.key(1), (37, 1, 4))  # odd: padded

def planner(devices, **kw):
    cfg = RandomShooterConfig(num_samples=37, horizon=5, devices=devices, **kw)
    return make_model_planner(model, cfg, CostConfig())

# mean propagation has no randomness: the split must not change a single cost (chunked on each
# device; chunking alone is checked in process below)
one = planner(1, chunk=8)[1].score(problem, cand, key)
two = jax.jit(planner(2, chunk=8)[1].score)(problem, cand, key)
assert two.shape == (37,), two.shape
np.testing.assert_allclose(np.asarray(two), np.asarray(one), rtol=2e-5, atol=1e-5)
assert len(jax.jit(planner(0)[1].score)(problem, cand, key)) == 37  # 0: all devices

# a whole plan, single state and vmapped over a batch of 3 states
p1, p2 = planner(1)[0], planner(2)[0]
a1 = jax.jit(p1.plan)(p1.init(), problem, key)[1]
a2 = jax.jit(p2.plan)(p2.init(), problem, key)[1]
np.testing.assert_array_equal(np.asarray(a1.action), np.asarray(a2.action))
np.testing.assert_allclose(float(a1.cost), float(a2.cost), rtol=2e-5)
b1, b2 = batch_planner(p1), batch_planner(p2)
bs = lambda x: jnp.stack([x, x * 0.9, x * 1.1])
bprob = ModelProblem(params, norm, bs(states), bs(past))
keys = jax.random.split(key, 3)
r1 = jax.jit(b1.plan)(b1.init(3), bprob, keys)[1]
r2 = jax.jit(b2.plan)(b2.init(3), bprob, keys)[1]
np.testing.assert_array_equal(np.asarray(r1.action), np.asarray(r2.action))

# sampled propagation: each device folds its index into the key (shards differ, all finite)
ts = planner(2, propagation="ts1", num_particles=3)[1]
c = np.asarray(jax.jit(ts.score)(problem, cand, key))
assert c.shape == (37,) and np.isfinite(c).all()
twice = jnp.concatenate([cand[:19], cand[:19]])  # the same 19 candidates on both devices
c = np.asarray(jax.jit(ts.score)(problem, twice, key))
assert not np.allclose(c[:19], c[19:]), "both devices drew the same noise"
print("SPLIT_OK")
"""


def test_split_over_two_cpu_devices_matches_one_device():
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": root}
    env["XLA_FLAGS"] = xla_flags()  # no inherited device count: the script sets its own
    p = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=300
    )
    if "SPLIT_OK" not in p.stdout:
        pytest.fail(p.stdout[-2000:] + p.stderr[-4000:])


def test_more_devices_than_present_is_a_clear_error():
    model, _, _ = build()
    n = jax.local_device_count()
    with pytest.raises(ValueError, match="use_cpu_devices"):
        make_rollout(model, make_cost(CostConfig()), 4, devices=n + 1)
    with pytest.raises(ValueError, match="local"):
        make_rollout(model, make_cost(CostConfig()), 4, devices=-1)


@pytest.mark.parametrize("n", [1, 40, 41, 99])
def test_chunks_of_equal_size_give_the_unchunked_costs(n):
    model, params, norm = build(seed=3)
    states, past = history(model.spec, seed=4)
    problem = ModelProblem(params, norm, states, past)
    cand = 30000.0 + 12000.0 * jax.random.uniform(jax.random.key(n), (n, 1, 4))
    key = jax.random.key(0)
    whole = make_rollout(model, make_cost(CostConfig()), 6, chunk=0).score(problem, cand, key)
    for chunk in (7, 20, 40):
        part = jax.jit(make_rollout(model, make_cost(CostConfig()), 6, chunk=chunk).score)
        np.testing.assert_allclose(
            np.asarray(part(problem, cand, key)), np.asarray(whole), rtol=2e-5, atol=1e-5
        )
    assert RandomShooterConfig().devices == 1  # the default leaves every plan on one device
    assert jnp.isfinite(whole).all()
