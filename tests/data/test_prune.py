"""Each pruning rule removes exactly the rows it should."""

import numpy as np
import pytest

from mbrl_jax.data import dataset as D
from mbrl_jax.data import prune as P

HOVER = np.array([36334, 36847, 39682, 33483], np.float32)


def _ds(n=10, flights=1, hz=50.0):
    """A calm flight at ``hz``: small state changes, a fresh PWM command every step."""
    rng = np.random.default_rng(0)
    states = rng.normal(scale=0.5, size=(n, 9)).astype(np.float32)
    states[:, 8] += 9.81
    nxt = states + rng.normal(scale=0.1, size=(n, 9)).astype(np.float32)
    actions = HOVER + 256.0 * np.arange(n)[:, None]
    fid = np.repeat(np.arange(flights), n // flights)
    t = np.tile(np.arange(n // flights) / hz, flights)
    return D.make_dataset(states, actions, nxt, fid, timestamps=t)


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


def test_stale_states_removes_exact_repeats_only():
    ds = _ds(n=8)
    nxt = ds.next_states.copy()
    nxt[2] = ds.states[2]  # the packet after step 2 never came: the old sample read again
    nxt[5] = ds.states[5]
    nxt[5, 0] += 1e-3  # one dim moved: a fresh sample, however close
    ds = ds._replace(next_states=nxt)
    assert _removed(P.stale_states(ds)) == [2]
    assert _removed(P.stale_states(_ds())) == []
    _, removed = P.prune(ds, {"stale_states": {}}, control_hz=50.0)
    assert removed == {"stale_states": 1}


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
    assert _removed(P.euler_jumps(ds, max_jump_deg=7.5)) == [1, 4]
    assert _removed(P.euler_jumps(ds, max_jump_deg=30.0)) == []
    # the same bound as a rate: 375 deg/s at 50 Hz is 7.5 deg per step
    assert _removed(P.euler_jumps(ds, max_rate_dps=375.0)) == [1, 4]
    assert _removed(P.euler_jumps(ds, max_rate_dps=375.0, control_hz=25.0)) == [4]


def test_euler_jumps_scales_with_the_timestamps_rate():
    """One physical motion (200 deg/s) logged at 25 and at 100 Hz: kept at both rates by the
    rate bound, while the authors' fixed 7.5 deg per step drops it at 25 Hz only."""
    for hz, expect_fixed in ((25.0, [2]), (100.0, [])):
        ds = _ds(n=6, hz=hz)
        s, ns = ds.states.copy(), ds.next_states.copy()
        ns[:, D.EULER] = s[:, D.EULER]
        ns[2, D.PITCH] = s[2, D.PITCH] + 200.0 / hz
        ds = ds._replace(next_states=ns)
        assert P.control_rate(ds) == pytest.approx(hz)
        assert _removed(P.euler_jumps(ds, max_rate_dps=1000.0)) == []
        assert _removed(P.euler_jumps(ds, max_rate_dps=150.0)) == [2]
        assert _removed(P.euler_jumps(ds, **P.PAPER_RULES["euler_jumps"])) == expect_fixed


def test_euler_jumps_without_a_rate_says_so():
    ds = _ds(n=4)._replace(timestamps=np.zeros(4))
    assert P.control_rate(ds) is None
    with pytest.raises(ValueError, match="no control rate; pass control_hz"):
        P.euler_jumps(ds)
    assert _removed(P.euler_jumps(ds, control_hz=50.0)) == []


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
    assert _removed(P.pwm_range(ds, **P.PAPER_RULES["pwm_range"])) == [1, 3, 4]
    assert _removed(P.pwm_range(ds)) == [3]  # default: saturation only
    assert _removed(P.pwm_range(ds, low=0.0, high=65535.0)) == []


def test_prune_combines_rules_and_counts():
    ds = _ds(n=8)
    a, ns = ds.actions.copy(), ds.next_states.copy()
    a[2] = a[1]  # dropped packet
    a[5, 0] = 100.0  # out of range
    ns[5, D.ROLL] = ds.states[5, D.ROLL] + 20.0  # the same row also jumps
    ds = ds._replace(actions=a, next_states=ns)
    out, removed = P.prune(ds, P.PAPER_RULES)
    assert len(out) == 6
    assert removed == {"dropped_packets": 1, "euler_jumps": 1, "accel_jumps": 0, "pwm_range": 1}
    np.testing.assert_array_equal(out.steps, [0, 1, 3, 4, 6, 7])
    # the defaults: 20 deg in one 50 Hz step is 1000 deg/s (removed), PWM 100 is in range
    out, removed = P.prune(ds)
    assert removed == {"dropped_packets": 1, "euler_jumps": 1, "accel_jumps": 0, "pwm_range": 0}
    np.testing.assert_array_equal(out.steps, [0, 1, 3, 4, 6, 7])
    # prune's control_hz reaches the rate rule: at 10 Hz the bound is 100 deg per step
    assert P.prune(ds, control_hz=10.0)[1]["euler_jumps"] == 0
    only, removed = P.prune(ds, {"pwm_range": {"low": 20000.0}})
    assert len(only) == 7 and removed == {"pwm_range": 1}
    assert len(P.prune(ds, {})[0]) == 8


def test_unknown_rule_lists_known():
    with pytest.raises(KeyError, match="known: \\['accel_jumps'"):
        P.prune(_ds(), {"nope": {}})


def test_explain_counts_rows_and_the_inputs_they_cost():
    """One dropped packet mid-flight costs 1 row and H=4 inputs (its own and the next 3)."""
    ds = _ds(n=20, flights=2)
    a = ds.actions.copy()
    a[5] = a[4]  # flight 0, step 5
    a[15, 0] = 65535.0  # flight 1, step 5: saturated, and ...
    a[16] = a[15]  # ... repeated in the next step (a second dropped packet)
    ds = ds._replace(actions=a)
    rep = P.explain(ds, history=4)
    assert rep["dropped_packets"] == {"rows": 2, "only": 1, "inputs": 8}
    assert rep["pwm_range"] == {"rows": 2, "only": 1, "inputs": 5}
    assert rep["euler_jumps"]["rows"] == 0 and rep["euler_jumps"]["inputs"] == 0
    # 2 flights x (10 - 3) inputs; removed rows 5, 15, 16 leave flight 0 steps 0-4 (2 inputs),
    # 6-9 (1) and flight 1 steps 0-4 (2), 7-9 (0)
    assert rep["total"] == {"rows": 3, "inputs": 9, "inputs_before": 14, "inputs_after": 5}
    text = P.format_explain(rep, len(ds))
    assert "dropped_packets" in text and "inputs 14 -> 5" in text
