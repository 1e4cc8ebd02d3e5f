"""Each pruning rule removes exactly the rows it should."""

import numpy as np
import pytest

from mbrl_jax.data import dataset as D
from mbrl_jax.data import prune as P

HOVER = np.array([36334, 36847, 39682, 33483], np.float32)


def _ds(n=10, flights=1):
    """A calm flight: small state changes, a fresh PWM command every step."""
    rng = np.random.default_rng(0)
    states = rng.normal(scale=0.5, size=(n, 9)).astype(np.float32)
    states[:, 8] += 9.81
    nxt = states + rng.normal(scale=0.1, size=(n, 9)).astype(np.float32)
    actions = HOVER + 256.0 * np.arange(n)[:, None]
    fid = np.repeat(np.arange(flights), n // flights)
    return D.make_dataset(states, actions, nxt, fid)


def _removed(mask):
    return np.flatnonzero(~mask).tolist()


def test_calm_data_is_kept_by_every_rule():
    ds = _ds()
    for name, params in P.DEFAULT_RULES.items():
        assert _removed(P.get_rule(name)(ds, **params)) == [], name


def test_dropped_packets_removes_repeats_within_a_flight_only():
    ds = _ds(n=10, flights=2)
    a = ds.actions.copy()
    a[3] = a[2]  # repeat inside flight 0
    a[5] = a[4]  # row 5 starts flight 1: equal to flight 0's last row is not a repeat
    a[8] = a[7]
    a[9] = a[7]  # run of three in flight 1
    ds = ds._replace(actions=a)
    assert _removed(P.dropped_packets(ds)) == [3, 8, 9]
    assert _removed(P.dropped_packets(ds, min_repeats=2)) == [9]
    # order-independent: the same rows are removed when rows are shuffled
    perm = np.random.default_rng(1).permutation(10)
    keep = P.dropped_packets(ds.select(perm))
    assert sorted(perm[~keep].tolist()) == [3, 8, 9]


def test_dropped_packets_ignores_repeat_across_a_gap():
    ds = _ds(n=6)
    a = ds.actions.copy()
    a[4] = a[2]
    ds = ds._replace(actions=a).select(np.array([0, 1, 2, 4, 5]))  # step 3 missing
    assert _removed(P.dropped_packets(ds)) == []


def test_euler_jumps_threshold_and_yaw_wrap():
    ds = _ds(n=6)
    s, ns = ds.states.copy(), ds.next_states.copy()
    s[:, D.EULER] = 0.0
    ns[:, D.EULER] = 0.0
    ns[1, D.ROLL] = 7.5  # exactly at the threshold: removed (>=)
    ns[2, D.PITCH] = -7.4  # just under: kept
    s[3, D.YAW], ns[3, D.YAW] = 179.0, -179.0  # wraps: a 2 degree change, kept
    s[4, D.YAW], ns[4, D.YAW] = 170.0, -170.0  # 20 degrees through ±180: removed
    ds = ds._replace(states=s, next_states=ns)
    assert _removed(P.euler_jumps(ds)) == [1, 4]
    assert _removed(P.euler_jumps(ds, max_jump_deg=30.0)) == []


def test_accel_jumps():
    ds = _ds(n=5)
    ns = ds.next_states.copy()
    ns[2, 6] = ds.states[2, 6] + 8.0
    ns[3, 8] = ds.states[3, 8] - 7.9
    ds = ds._replace(next_states=ns)
    assert _removed(P.accel_jumps(ds)) == [2]
    assert _removed(P.accel_jumps(ds, max_jump=7.0)) == [2, 3]


def test_pwm_range_inclusive_bounds():
    ds = _ds(n=6)
    a = ds.actions.copy()
    a[0, 0] = 20000.0  # on the bound: kept
    a[1, 1] = 19999.0
    a[2, 2] = 65500.0  # on the bound: kept
    a[3, 3] = 65535.0
    a[4, 0] = 0.0
    ds = ds._replace(actions=a)
    assert _removed(P.pwm_range(ds)) == [1, 3, 4]
    assert _removed(P.pwm_range(ds, low=0.0, high=65535.0)) == []


def test_prune_combines_rules_and_counts():
    ds = _ds(n=8)
    a, ns = ds.actions.copy(), ds.next_states.copy()
    a[2] = a[1]  # dropped packet
    a[5, 0] = 100.0  # out of range
    ns[5, D.ROLL] = ds.states[5, D.ROLL] + 20.0  # the same row also jumps
    ds = ds._replace(actions=a, next_states=ns)
    out, removed = P.prune(ds)
    assert len(out) == 6
    assert removed == {"dropped_packets": 1, "euler_jumps": 1, "accel_jumps": 0, "pwm_range": 1}
    np.testing.assert_array_equal(out.steps, [0, 1, 3, 4, 6, 7])
    only, removed = P.prune(ds, {"pwm_range": {}})
    assert len(only) == 7 and removed == {"pwm_range": 1}
    assert len(P.prune(ds, {})[0]) == 8


def test_unknown_rule_lists_known():
    with pytest.raises(KeyError, match="known: \\['accel_jumps'"):
        P.prune(_ds(), {"nope": {}})
