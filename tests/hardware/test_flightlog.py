"""Flight journals: append, read back, survive truncation and corruption, export to the dataset."""

import os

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
    np.testing.assert_allclose(ds.zrange, [0.0, 0.01, np.nan], rtol=1e-6)


def _v1_journal(path, n):
    """A journal as written before the height channel: 124-byte steps, no zrange."""
    import json
    import struct
    import zlib

    meta = json.dumps({"flight_id": 1, "step_format": flightlog.STEP_FORMAT_V1}).encode()
    out = flightlog.MAGIC + struct.pack("<I", len(meta)) + meta
    for k in range(n):
        r = _rec(k, k)
        payload = struct.pack(
            flightlog.STEP_FORMAT_V1, *r[:8], *r.state, r.vbat, *r.pwm_sent, *r.pwm_raw,
            *r.pwm_logged,
        )  # fmt: skip
        head = struct.pack("<BH", flightlog.KIND_STEP, len(payload))
        out += head + payload + struct.pack("<I", zlib.crc32(head + payload))
    with open(path, "wb") as f:
        f.write(out)


def test_journals_from_before_the_height_channel_read_with_nan(tmp_path):
    path = str(tmp_path / "flight_0001.mbrlog")
    _v1_journal(path, 5)
    fl = flightlog.read_flight(path)
    assert len(fl.steps["step"]) == 5 and not fl.truncated and fl.damaged == 0
    np.testing.assert_array_equal(fl.steps["state"][3], np.arange(9, dtype=np.float32) + 3)
    assert np.all(np.isnan(fl.steps["zrange"]))
    assert len(flightlog.flight_to_dataset(fl)) == 4


def test_an_unknown_step_format_is_a_one_line_error(tmp_path):
    path = str(tmp_path / "flight_0002.mbrlog")
    _write(path, 3)
    with open(path, "rb") as f:
        data = f.read()
    with open(path, "wb") as f:
        f.write(data.replace(flightlog.STEP_FORMAT.encode(), b"<IHiBBddd9ff4f4f4fd"))  # same length
    with pytest.raises(dataset.DatasetFormatError, match="step format .* unknown") as e:
        flightlog.read_flight(path)
    assert "\n" not in str(e.value)
