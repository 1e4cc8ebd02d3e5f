"""Flight journals: append, read back, survive truncation and corruption, export to the dataset."""

import os
import struct

import numpy as np
import pytest

from mbrl_jax.data import dataset
from mbrl_jax.hardware import flightlog


def _rec(k, echo, pwm=36352.0):
    state = np.arange(9, dtype=np.float32) + k
    p = np.full(4, pwm, np.float32)
    return flightlog.StepRecord(
        k,
        k + 1,
        echo,
        int(k > 2),
        flightlog.FLAG_NEW_SAMPLE,
        0.02 * k,
        0.02 * k - 0.001,
        0.02 * k + 0.0005,
        state,
        3.9,
        p,
        p,
        p,
    )


def _write(path, n, echo_fn=lambda k: k):
    w = flightlog.FlightLogWriter(path, {"flight_id": 3}, 0.05)
    for k in range(n):
        w.step(_rec(k, echo_fn(k)))
    w.event(event="stop", reason="COMPLETED", message="done")
    w.close()


def test_round_trip_and_dataset(tmp_path):
    path = str(tmp_path / "flight_0003.mbrlog")
    _write(path, 10)
    fl = flightlog.read_flight(path)
    assert not fl.truncated and fl.header["flight_id"] == 3 and fl.stop["reason"] == "COMPLETED"
    assert len(fl.steps["step"]) == 10
    np.testing.assert_array_equal(fl.steps["state"][4], np.arange(9) + 4)
    ds = flightlog.flight_to_dataset(fl)
    # echo of step k+1 is k+1 == seq of step k: every consecutive pair is paired
    assert len(ds) == 9 and np.all(ds.flight_ids == 3)
    np.testing.assert_array_equal(ds.next_states[0], ds.states[1])
    npz = flightlog.export_npz(path)
    loaded = dataset.load(npz)
    assert loaded.fingerprint() == ds.fingerprint()


def test_unpaired_rows_are_dropped(tmp_path):
    path = str(tmp_path / "flight_0000.mbrlog")
    _write(path, 10, echo_fn=lambda k: k - 1 if k == 5 else k)  # step 5 answers an older command
    ds = flightlog.flight_to_dataset(flightlog.read_flight(path))
    assert len(ds) == 8 and 4 not in ds.steps
    assert len(flightlog.flight_to_dataset(flightlog.read_flight(path), False)) == 9


def test_truncated_and_corrupt_tail(tmp_path):
    path = str(tmp_path / "flight_0001.mbrlog")
    _write(path, 20)
    size = os.path.getsize(path)
    with open(path, "r+b") as f:
        f.truncate(size - 40)  # cut into the stop event / last step
    fl = flightlog.read_flight(path)
    assert fl.truncated and len(fl.steps["step"]) >= 19
    with open(path, "r+b") as f:
        f.seek(-60, os.SEEK_END)
        f.write(b"\xff" * 10)
    fl = flightlog.read_flight(path)
    assert fl.truncated and len(fl.steps["step"]) >= 18


def test_ids_and_load_dir(tmp_path):
    d = str(tmp_path)
    assert flightlog.next_flight_id(d) == 0
    _write(flightlog.journal_path(d, 0), 5)
    _write(flightlog.journal_path(d, 1), 5)
    assert flightlog.next_flight_id(d) == 2
    assert len(flightlog.load_flights(d)) == 8
    with pytest.raises(FileExistsError):
        flightlog.FlightLogWriter(flightlog.journal_path(d, 0), {"flight_id": 0})


def test_zrange_is_journaled_and_exported(tmp_path):
    path = str(tmp_path / "flight_0000.mbrlog")
    w = flightlog.FlightLogWriter(path, {"flight_id": 0})
    for k in range(4):
        w.step(_rec(k, k)._replace(zrange=0.01 * k if k != 2 else float("nan")))
    w.close()
    fl = flightlog.read_flight(path)
    np.testing.assert_allclose(fl.steps["zrange"], [0.0, 0.01, np.nan, 0.03], rtol=1e-6)
    ds = flightlog.flight_to_dataset(fl)  # rows (s_k, a_k, s_k+1): zrange of s_k
    # step 2's NaN holds step 1's reading (20 ms old; the default hold is 0.1 s)
    np.testing.assert_allclose(ds.zrange, [0.0, 0.01, 0.01], rtol=1e-6)


HZ, HOLD_S, T0 = 100.0, 0.045, 1234.5  # the hold: 4 steps of 10 ms, not 5
NAN_STEPS = [0, 1, *range(10, 13), *range(20, 28)]  # before the first reading; 3; 8 in a row


def _height_journal(path, flight_id, rng, n=40, header=None):
    """A flight of ``n`` paired steps at 100 Hz (deadlines from ``T0``) with a valid height
    except at :data:`NAN_STEPS`, random PWMs on the 256 grid and a slowly moving state."""
    w = flightlog.FlightLogWriter(path, {"flight_id": flight_id, **(header or {})})
    state = np.zeros(9, np.float32)
    for k in range(n):
        state = (state + rng.normal(0, 0.05, 9)).astype(np.float32)
        pwm = (rng.integers(120, 160, 4) * 256).astype(np.float32)
        t = T0 + k / HZ
        w.step(
            flightlog.StepRecord(
                k, k + 1, k, 1, flightlog.FLAG_NEW_SAMPLE, t, t - 0.002, t + 0.001, state, 3.9,
                pwm, pwm, pwm, np.nan if k in NAN_STEPS else 0.1 + 0.01 * k,
            )
        )  # fmt: skip
    w.close()


def _observed(steps, max_hold_s, channel="zrange"):
    """What the loop's Observer of a model observing ``channel`` hands the controller at each
    journaled step (NaN: it stops the flight there)."""
    from mbrl_jax.hardware.channels import Observer
    from mbrl_jax.hardware.safety import SafetyStop
    from sim.packets import StateSample

    ob, out = Observer((channel,), max_hold_s), []
    for k, (t, s) in enumerate(zip(steps["t_deadline"], steps["state"], strict=True)):
        sample = StateSample(s, 3.9, -1, np.zeros(4, np.float32), 0, t)
        sample = sample._replace(**{channel: steps[channel][k]})
        try:
            out.append(ob(sample, t)[9])
        except SafetyStop:
            out.append(np.nan)
    return np.array(out, np.float32)


def test_the_velocity_estimate_is_exported_as_the_loop_observes_it(tmp_path):
    """A journal's velocities become the dataset's vel_x / vel_y / vel_z, each NaN held as the
    Observer of a model with that channel holds it (a hover_drift model trains on them)."""
    path = str(tmp_path / "flight_0000.mbrlog")
    w = flightlog.FlightLogWriter(path, {"flight_id": 0, "link_timeout_s": HOLD_S})
    rng = np.random.default_rng(0)
    vel = rng.normal(0, 0.3, (40, 3)).astype(np.float32)
    vel[NAN_STEPS] = np.nan
    for k in range(40):
        t = T0 + k / HZ
        r = _rec(k, k)._replace(t_deadline=t, zrange=0.3)
        w.step(r._replace(vel_x=vel[k, 0], vel_y=vel[k, 1], vel_z=vel[k, 2]))
    w.close()
    fl = flightlog.read_flight(path)
    ds = flightlog.flight_to_dataset(fl)
    assert len(ds) == 39
    for i, name in enumerate(("vel_x", "vel_y", "vel_z")):
        got = getattr(ds, name)
        np.testing.assert_array_equal(got, _observed(fl.steps, HOLD_S, name)[:39])
        np.testing.assert_array_equal(got[10:13], np.full(3, vel[9, i]))  # held
        np.testing.assert_array_equal(np.flatnonzero(np.isnan(got)), [0, 1, 24, 25, 26, 27])
        np.testing.assert_array_equal(got[30:39], vel[30:39, i])


def test_missing_heights_hold_as_the_loop_holds_them_and_a_height_model_trains(tmp_path):
    """NaN heights in a journal: the export holds each as the loop's Observer does (the header's
    ``link_timeout_s``, on the deadlines); rows still without a height are gaps for a zrange
    model (counted in ``prune_removed``) and training rows of an IMU-only model."""
    import jax

    from mbrl_jax.data.history import history_rows, stack_history
    from mbrl_jax.models.dynamics import make_dynamics
    from mbrl_jax.training.config import ModelConfig, TrainConfig, dynamics_spec
    from mbrl_jax.training.fit import fit

    rng, d = np.random.default_rng(0), str(tmp_path)
    for fid in (0, 1):
        _height_journal(flightlog.journal_path(d, fid), fid, rng, header={"link_timeout_s": HOLD_S})
    fl = flightlog.read_flight(flightlog.journal_path(d, 0))
    ds = flightlog.flight_to_dataset(fl)
    assert len(ds) == 39 and np.array_equal(ds.steps, np.arange(39))
    z = fl.steps["zrange"]
    expect = z.astype(np.float32).copy()
    expect[10:13] = z[9]  # held, 10-30 ms old
    expect[20:24] = z[19]  # held up to 40 ms; 50 ms is past the 45 ms hold
    np.testing.assert_array_equal(ds.zrange, expect[:39])
    np.testing.assert_array_equal(ds.zrange, _observed(fl.steps, HOLD_S)[:39])
    no_height = np.flatnonzero(np.isnan(ds.zrange))
    np.testing.assert_array_equal(no_height, [0, 1, 24, 25, 26, 27])
    # a journal without link_timeout_s holds for the default 0.1 s: all 8 steps of 20..27
    _height_journal(str(tmp_path / "old" / "flight_0000.mbrlog"), 0, np.random.default_rng(0))
    old = flightlog.read_flight(str(tmp_path / "old" / "flight_0000.mbrlog"))
    np.testing.assert_array_equal(
        flightlog.flight_to_dataset(old).zrange, _observed(old.steps, 0.1)[:39]
    )

    data = flightlog.load_flights(d)
    cfg = TrainConfig(epochs=2, progress=False)
    tiny = dict(num_members=2, hidden=[16, 16])
    height = make_dynamics(dynamics_spec(ModelConfig(extra_channels=["zrange"], **tiny)))
    fitted = fit(height, data, cfg, jax.random.key(0))
    assert fitted.prune_removed["no_zrange"] == 12 and sum(fitted.prune_removed.values()) == 12
    st = stack_history(data, 4, ("zrange",))
    assert np.isfinite(st.states).all() and np.isfinite(st.next_states).all()
    assert fitted.num_train + fitted.num_val == len(st.rows)
    # no input of the height model has a row without a height as a history step or target
    lag = history_rows(data, 4)[st.rows]
    gaps = np.isnan(data.zrange)
    assert not gaps[lag].any() and not gaps[st.rows + 1].any()
    imu = make_dynamics(dynamics_spec(ModelConfig(**tiny)))
    imu_fit = fit(imu, data, cfg, jax.random.key(0))
    assert imu_fit.num_train + imu_fit.num_val == len(stack_history(data, 4).rows) == 2 * 36
    assert imu_fit.prune_removed == {k: 0 for k in imu_fit.prune_removed}
    # per flight: rows 5..37 have a full history with heights (rows 0 and 1 have none) and a
    # target; 23..30 touch the gap 24..27
    assert len(st.rows) == 2 * (33 - 8)


def _old_journal(path, n, fmt=flightlog.STEP_FORMAT_V1, header=None):
    """A journal as an older version wrote it, by hand: ``STEP_FORMAT_V1`` (before the height
    channel: 124-byte steps, no zrange; its header may lack ``step_format``) or
    ``STEP_FORMAT_V2`` (before the velocity channels: 128-byte steps ending in zrange)."""
    import json
    import struct
    import zlib

    header = {"flight_id": 1, "step_format": fmt} if header is None else header
    meta = json.dumps(header).encode()
    out = flightlog.MAGIC + struct.pack("<I", len(meta)) + meta
    for k in range(n):
        r = _rec(k, k)
        zrange = (0.1 + 0.01 * k,) if fmt == flightlog.STEP_FORMAT_V2 else ()
        payload = struct.pack(
            fmt, *r[:8], *r.state, r.vbat, *r.pwm_sent, *r.pwm_raw, *r.pwm_logged, *zrange,
        )  # fmt: skip
        head = struct.pack("<BH", flightlog.KIND_STEP, len(payload))
        out += head + payload + struct.pack("<I", zlib.crc32(head + payload))
    with open(path, "wb") as f:
        f.write(out)


@pytest.mark.parametrize("header", [None, {"flight_id": 1}])
def test_journals_from_before_the_height_channel_read_with_nan(tmp_path, header):
    path = str(tmp_path / "flight_0001.mbrlog")
    _old_journal(path, 5, header=header)
    fl = flightlog.read_flight(path)
    assert len(fl.steps["step"]) == 5 and not fl.truncated and fl.damaged == 0
    np.testing.assert_array_equal(fl.steps["state"][3], np.arange(9, dtype=np.float32) + 3)
    for name in ("zrange", "vel_x", "vel_y", "vel_z"):
        assert np.all(np.isnan(fl.steps[name])), name
    assert len(flightlog.flight_to_dataset(fl)) == 4


def test_journals_from_before_the_velocity_channels_read_with_nan(tmp_path):
    assert struct.calcsize(flightlog.STEP_FORMAT_V2) == 128 < flightlog.STEP_SIZE == 140
    path = str(tmp_path / "flight_0001.mbrlog")
    _old_journal(path, 6, flightlog.STEP_FORMAT_V2)
    fl = flightlog.read_flight(path)
    assert len(fl.steps["step"]) == 6 and not fl.truncated and fl.damaged == 0
    np.testing.assert_allclose(fl.steps["zrange"], 0.1 + 0.01 * np.arange(6), rtol=1e-6)
    np.testing.assert_array_equal(fl.steps["pwm_logged"][5], np.full(4, 36352.0))
    for name in ("vel_x", "vel_y", "vel_z"):
        assert fl.steps[name].shape == (6,) and np.all(np.isnan(fl.steps[name])), name
    assert len(flightlog.flight_to_dataset(fl)) == 5


def test_the_velocity_estimate_is_journaled(tmp_path):
    path = str(tmp_path / "flight_0000.mbrlog")
    w = flightlog.FlightLogWriter(path, {"flight_id": 0})
    vel = np.array([[0.1, -0.2, 0.3], [np.nan] * 3, [-1.5, 2.25, -0.125]])
    for k, v in enumerate(vel):
        w.step(_rec(k, k)._replace(zrange=0.5, vel_x=v[0], vel_y=v[1], vel_z=v[2]))
    w.close()
    fl = flightlog.read_flight(path)
    assert fl.header["step_format"] == flightlog.STEP_FORMAT and not fl.truncated
    got = np.stack([fl.steps["vel_x"], fl.steps["vel_y"], fl.steps["vel_z"]], -1)
    np.testing.assert_allclose(got, vel, rtol=1e-6)  # float32, NaN where none was logged
    np.testing.assert_allclose(fl.steps["zrange"], 0.5)


def test_an_unknown_step_format_is_a_one_line_error(tmp_path):
    path = str(tmp_path / "flight_0002.mbrlog")
    _write(path, 3)
    with open(path, "rb") as f:
        data = f.read()
    with open(path, "wb") as f:
        f.write(
            data.replace(flightlog.STEP_FORMAT.encode(), b"<IHiBBddd9ff4f4f4ff3d")
        )  # same length
    with pytest.raises(dataset.DatasetFormatError, match="step format .* unknown") as e:
        flightlog.read_flight(path)
    assert "\n" not in str(e.value)
