"""History stacking: ξ_t layout, never across flights, never across a pruned gap."""

import numpy as np
import pytest

from mbrl_jax.data import dataset as D
from mbrl_jax.data.history import (
    channel_readings,
    flatten_input,
    future_rows,
    history_rows,
    next_state_channels,
    ordered_channels,
    stack_history,
    state_channels,
    unread_rows,
    valid_history_mask,
)


def _flights(lengths, seed=0):
    """Rows of consecutive flights; each state encodes (flight, step) so leaks are visible."""
    rng = np.random.default_rng(seed)
    fid = np.concatenate([np.full(n, i) for i, n in enumerate(lengths)])
    step = np.concatenate([np.arange(n) for n in lengths])
    n = len(fid)
    states = rng.normal(size=(n, 9))
    states[:, 0], states[:, 1] = fid, step
    actions = rng.uniform(20000, 60000, size=(n, 4))
    actions[:, 0] = 1000 * fid + step
    return D.make_dataset(states, actions, rng.normal(size=(n, 9)), fid, steps=step)


def _brute_force(ds, h):
    """Independent reference: for each row, find rows (same flight, step - k) by search."""
    out = []
    for i in range(len(ds)):
        lag = []
        for k in range(h):
            hit = np.flatnonzero(
                (ds.flight_ids == ds.flight_ids[i]) & (ds.steps == ds.steps[i] - k)
            )
            lag.append(hit[0] if hit.size else -1)
        if min(lag) >= 0:
            out.append((i, lag))
    return out


def test_layout_is_newest_first_and_matches_paper_order():
    ds = _flights([6])
    st = stack_history(ds, history=4)
    np.testing.assert_array_equal(st.rows, [3, 4, 5])
    # row 3's history is rows 3, 2, 1, 0 (newest first)
    np.testing.assert_array_equal(st.states[0, :, 1], [3, 2, 1, 0])
    np.testing.assert_array_equal(st.actions[0, :, 0], [3, 2, 1, 0])
    np.testing.assert_array_equal(st.next_states, ds.next_states[3:])
    xi = flatten_input(st.states, st.actions)
    assert xi.shape == (3, 52)
    # ξ_t = [s_t, s_t-1, s_t-2, s_t-3, a_t, a_t-1, a_t-2, a_t-3]
    np.testing.assert_array_equal(xi[0, :9], ds.states[3])
    np.testing.assert_array_equal(xi[0, 27:36], ds.states[0])
    np.testing.assert_array_equal(xi[0, 36:40], ds.actions[3])
    np.testing.assert_array_equal(xi[0, 48:52], ds.actions[0])


def test_never_crosses_flights():
    ds = _flights([5, 2, 7, 4])
    st = stack_history(ds, history=3)
    # each flight of length L gives L - 2 inputs; the 2-step flight gives none
    assert len(st.rows) == 3 + 0 + 5 + 2
    for k in range(3):
        assert np.all(st.states[:, k, 0] == st.states[:, 0, 0]), "history mixes flights"
        np.testing.assert_array_equal(st.states[:, k, 1], st.states[:, 0, 1] - k)


def test_never_jumps_a_pruned_gap():
    ds = _flights([10])
    keep = np.ones(10, bool)
    keep[4] = False  # a pruned row in mid-flight
    st = stack_history(ds.select(keep), history=3)
    # steps 2, 3 have full history before the gap; after it, steps 7, 8, 9 (5 and 6 lack 4)
    np.testing.assert_array_equal(st.states[:, 0, 1], [2, 3, 7, 8, 9])
    assert not np.any(st.states[:, :, 1] == 4)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_layout_matches_brute_force_even_when_rows_interleave(seed):
    rng = np.random.default_rng(seed)
    ds = _flights(rng.integers(1, 12, size=6), seed=seed)
    ds = ds.select(rng.random(len(ds)) > 0.15)  # random pruning
    ds = ds.select(rng.permutation(len(ds)))  # any row order (e.g. interleaved flights)
    for h in (1, 2, 4):
        ref = _brute_force(ds, h)
        st = stack_history(ds, history=h)
        np.testing.assert_array_equal(st.rows, [i for i, _ in ref])
        lag = history_rows(ds, h)[st.rows]
        np.testing.assert_array_equal(lag, [lags for _, lags in ref])
        np.testing.assert_array_equal(st.states, ds.states[lag])
        np.testing.assert_array_equal(valid_history_mask(ds, h)[st.rows], True)
        assert valid_history_mask(ds, h).sum() == len(ref)


def test_history_one_keeps_every_row_and_bad_history_raises():
    ds = _flights([3, 3])
    assert len(stack_history(ds, history=1).rows) == 6
    with pytest.raises(ValueError, match="history must be >= 1"):
        stack_history(ds, history=0)


def test_extra_channel_vbat():
    ds = _flights([5])
    ds = ds._replace(vbat=np.linspace(4.1, 3.9, 5).astype(np.float32))
    st = stack_history(ds, history=2, extra_channels=("vbat",))
    assert st.states.shape == (4, 2, 10)
    np.testing.assert_allclose(st.states[:, 0, 9], ds.vbat[1:])
    np.testing.assert_allclose(st.states[:, 1, 9], ds.vbat[:-1])
    assert flatten_input(st.states, st.actions).shape == (4, 2 * 10 + 2 * 4)
    with pytest.raises(ValueError, match="NaN vbat"):
        state_channels(ds._replace(vbat=np.full(5, np.nan, np.float32)), ("vbat",))
    with pytest.raises(ValueError, match="unknown extra state channel 'temp'"):
        state_channels(ds, ("temp",))


def test_previous_rows():
    ds = _flights([3, 2])
    np.testing.assert_array_equal(D.previous_rows(ds), [-1, 0, 1, -1, 3])
    shuffled = ds.select(np.array([4, 2, 0, 3, 1]))
    # shuffled rows: 0=(f1,s1) 1=(f0,s2) 2=(f0,s0) 3=(f1,s0) 4=(f0,s1)
    np.testing.assert_array_equal(D.previous_rows(shuffled), [3, 4, -1, -1, 2])


def test_future_rows_follow_each_flight_and_stop_at_its_end_or_a_gap():
    ds = _flights([3, 2])  # rows 0-2: flight 0 steps 0-2; rows 3-4: flight 1 steps 0-1
    np.testing.assert_array_equal(
        future_rows(ds, 2), [[1, 2], [2, -1], [-1, -1], [4, -1], [-1, -1]]
    )
    gap = ds.select(np.array([0, 2, 3, 4]))  # flight 0's step 1 pruned
    np.testing.assert_array_equal(future_rows(gap, 1)[:, 0], [-1, -1, 3, -1])
    for k in range(1, 3):  # the inverse of the history: t+k's history holds t at lag k
        fut, lag = future_rows(ds, k)[:, -1], history_rows(ds, k + 1)[:, -1]
        np.testing.assert_array_equal(lag[fut[fut >= 0]], np.flatnonzero(fut >= 0))
    with pytest.raises(ValueError, match="horizon"):
        future_rows(ds, 0)


def test_zrange_is_a_predicted_channel_with_the_next_rows_reading():
    ds = _flights([5, 3])  # flights 0 and 1, rows 0..4 and 5..7
    z = np.arange(8, dtype=np.float32) / 10.0
    ds = ds._replace(zrange=z, vbat=np.full(8, 3.9, np.float32))
    # named in any order, the state is [9 logged, zrange (predicted), vbat (input)]
    st = stack_history(ds, history=2, extra_channels=("vbat", "zrange"))
    # full history and a next row in the same flight: rows 1..3 and 6 (4 and 7 end a flight)
    np.testing.assert_array_equal(st.rows, [1, 2, 3, 6])
    assert st.states.shape == (4, 2, 11) and st.next_states.shape == (4, 10)
    np.testing.assert_allclose(st.states[:, 0, 9], z[st.rows])
    np.testing.assert_allclose(st.states[:, 1, 9], z[st.rows - 1])
    np.testing.assert_allclose(st.states[:, :, 10], 3.9)
    np.testing.assert_allclose(st.next_states[:, 9], z[st.rows + 1])  # the next row's reading
    np.testing.assert_allclose(st.next_states[:, :9], ds.next_states[st.rows])
    nxt = next_state_channels(ds, ("zrange",))
    assert np.isnan(nxt[4, 9]) and np.isnan(nxt[7, 9]) and nxt[3, 9] == np.float32(0.4)
    # an input channel alone keeps every row with a full history
    assert len(stack_history(ds, history=2, extra_channels=("vbat",)).rows) == 6
    with pytest.raises(ValueError, match="NaN zrange rows \\(no height sensor logged\\)"):
        state_channels(ds._replace(zrange=np.full(8, np.nan, np.float32)), ("zrange",))
    assert ordered_channels(("vbat", "zrange")) == ("zrange", "vbat")


def test_a_row_without_a_channel_reading_is_a_gap_for_a_model_of_that_channel_only():
    ds = _flights([8, 6])  # rows 0..7 and 8..13
    z = np.arange(14, dtype=np.float32) / 10.0
    z[[0, 4, 11]] = np.nan  # no height at flight 0 steps 0 and 4, flight 1 step 3
    ds = ds._replace(zrange=z, vbat=np.full(14, 3.9, np.float32))
    st = stack_history(ds, history=2, extra_channels=("zrange",))
    # rows with a predecessor and a successor, none of the three without a height: the same as
    # removing the rows without one (a pruned gap)
    np.testing.assert_array_equal(st.rows, [2, 6, 9])
    ref = stack_history(ds.select(np.isfinite(z)), history=2, extra_channels=("zrange",))
    np.testing.assert_array_equal(st.states, ref.states)
    np.testing.assert_array_equal(st.next_states, ref.next_states)
    np.testing.assert_allclose(st.states[:, 0, 9], z[st.rows])
    np.testing.assert_allclose(st.next_states[:, 9], z[st.rows + 1])
    assert np.isfinite(st.states).all() and np.isfinite(st.next_states).all()
    assert unread_rows(ds, ("vbat", "zrange")) == {"no_zrange": 3}
    np.testing.assert_array_equal(channel_readings(ds, ("zrange",)), np.isfinite(z))
    # a model without the channel keeps every row
    assert len(stack_history(ds, history=2).rows) == 12
    assert len(stack_history(ds, history=2, extra_channels=("vbat",)).rows) == 12
    assert unread_rows(ds) == {} and channel_readings(ds).all()
    with pytest.raises(ValueError, match="no zrange reading \\(no height sensor logged\\)"):
        stack_history(ds._replace(zrange=np.full(14, np.nan, np.float32)), 2, ("zrange",))
