"""Dataset schema, save/load round trip, and the errors a bad file gives."""

import zipfile

import numpy as np
import pytest

from mbrl_jax.data import dataset as D


def _ds(n=12, flights=2, seed=0):
    rng = np.random.default_rng(seed)
    return D.make_dataset(
        states=rng.normal(size=(n, 9)),
        actions=rng.uniform(20000, 60000, size=(n, 4)),
        next_states=rng.normal(size=(n, 9)),
        flight_ids=np.repeat(np.arange(flights), n // flights),
        timestamps=np.arange(n) * 0.02,
        vbat=np.full(n, 3.9),
    )


def _write_npz(path, **arrays):
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def _fields(ds):
    return {"schema": np.array(D.SCHEMA), "version": np.array(D.VERSION), **ds._asdict()}


def test_make_dataset_fills_defaults_and_casts():
    ds = D.make_dataset(np.zeros((5, 9)), np.zeros((5, 4)), np.zeros((5, 9)), [0, 0, 1, 1, 1])
    assert ds.states.dtype == np.float32 and ds.timestamps.dtype == np.float64
    np.testing.assert_array_equal(ds.steps, [0, 1, 0, 1, 2])
    np.testing.assert_array_equal(ds.seq_ids, ds.steps)
    assert np.all(np.isnan(ds.vbat)) and len(ds) == 5 and ds.num_flights == 2


def test_scalar_flight_id_broadcasts():
    ds = D.make_dataset(np.zeros((3, 9)), np.zeros((3, 4)), np.zeros((3, 9)), 7)
    np.testing.assert_array_equal(ds.flight_ids, [7, 7, 7])


def test_round_trip_is_exact(tmp_path):
    ds = _ds()
    D.save(tmp_path / "d.npz", ds)
    back = D.load(tmp_path / "d.npz")
    for name, a, b in zip(ds._fields, ds, back, strict=True):
        assert a.dtype == b.dtype, name
        np.testing.assert_array_equal(a, b, err_msg=name)
    assert back.fingerprint() == ds.fingerprint()
    assert not list(tmp_path.glob("*.tmp"))  # the temp file was renamed away


def test_fingerprint_changes_with_any_value():
    ds = _ds()
    other = ds._replace(seq_ids=ds.seq_ids.copy())
    other.seq_ids[3] += 1
    assert other.fingerprint() != ds.fingerprint()
    assert ds.select(np.arange(len(ds))).fingerprint() == ds.fingerprint()


def test_concatenate_and_select():
    a, b = _ds(seed=1), _ds(seed=2)
    c = D.concatenate([a, D.empty_dataset(), b])
    assert len(c) == len(a) + len(b)
    np.testing.assert_array_equal(c.states[len(a) :], b.states)
    assert len(D.concatenate([])) == 0
    sel = c.select(c.flight_ids == 1)
    assert len(sel) == 12 and np.all(sel.flight_ids == 1)


@pytest.mark.parametrize(
    "field, bad, words",
    [
        ("states", np.zeros((12, 8), np.float32), ["'states'", "shape"]),
        ("actions", np.zeros((12, 4), np.float64), ["'actions'", "dtype"]),
        ("flight_ids", np.zeros(12, np.int64), ["'flight_ids'", "dtype"]),
        ("vbat", np.zeros((12, 1), np.float32), ["'vbat'", "shape"]),
        ("steps", np.zeros(11, np.int32), ["'steps'", "11 rows"]),
    ],
)
def test_wrong_shape_or_dtype_names_the_field(tmp_path, field, bad, words):
    arrays = _fields(_ds())
    arrays[field] = bad
    _write_npz(tmp_path / "bad.npz", **arrays)
    with pytest.raises(D.DatasetFormatError) as e:
        D.load(tmp_path / "bad.npz")
    for w in [str(tmp_path / "bad.npz"), *words]:
        assert w in str(e.value)


def test_wrong_version_names_the_field(tmp_path):
    arrays = _fields(_ds())
    arrays["version"] = np.array(D.VERSION + 1)
    _write_npz(tmp_path / "v.npz", **arrays)
    with pytest.raises(D.DatasetFormatError, match=f"field 'version' is {D.VERSION + 1}"):
        D.load(tmp_path / "v.npz")


def test_version_1_is_refused_unless_its_source_is_named(tmp_path, caplog):
    """Version 1 predates the firmware's pitch sign in the simulated log: refused in one line;
    ``v1_source='sim'`` negates the pitch of states and next states (and says so), ``'robot'``
    keeps a real Crazyflie's."""
    ds = _ds()
    arrays = {**_fields(ds), "version": np.array(1)}
    _write_npz(tmp_path / "v1.npz", **arrays)
    with pytest.raises(D.DatasetFormatError) as e:
        D.load(tmp_path / "v1.npz")
    msg = str(e.value)
    assert "\n" not in msg and "field 'version' is 1" in msg and "v1_source='sim'" in msg
    with caplog.at_level("WARNING", logger=D.__name__):
        sim = D.load(tmp_path / "v1.npz", v1_source="sim")
    assert "pitch negated" in caplog.text
    others = [i for i in range(9) if i != D.PITCH]
    for got, old in ((sim.states, ds.states), (sim.next_states, ds.next_states)):
        np.testing.assert_array_equal(got[:, D.PITCH], -old[:, D.PITCH])
        np.testing.assert_array_equal(got[:, others], old[:, others])
    np.testing.assert_array_equal(sim.actions, ds.actions)
    robot = D.load(tmp_path / "v1.npz", v1_source="robot")
    assert robot.fingerprint() == ds.fingerprint()
    # a current file is never converted, and an unknown source is an error
    D.save(tmp_path / "v2.npz", ds)
    assert D.load(tmp_path / "v2.npz", v1_source="sim").fingerprint() == ds.fingerprint()
    with pytest.raises(ValueError, match="v1_source"):
        D.load(tmp_path / "v2.npz", v1_source="real")


def test_foreign_npz_and_missing_fields(tmp_path):
    _write_npz(tmp_path / "foreign.npz", x=np.zeros(3), y=np.ones(2))
    with pytest.raises(D.DatasetFormatError, match="field 'schema' missing"):
        D.load(tmp_path / "foreign.npz")
    _write_npz(tmp_path / "other.npz", schema=np.array("someone.else"), version=np.array(1))
    with pytest.raises(D.DatasetFormatError, match="'schema' is 'someone.else'"):
        D.load(tmp_path / "other.npz")
    arrays = _fields(_ds())
    del arrays["seq_ids"]
    _write_npz(tmp_path / "missing.npz", **arrays)
    with pytest.raises(D.DatasetFormatError, match="field 'seq_ids' missing"):
        D.load(tmp_path / "missing.npz")


def test_non_npz_truncated_and_pickled_files_give_clear_errors(tmp_path):
    (tmp_path / "text.npz").write_text("hello, not a zip")
    with pytest.raises(D.DatasetFormatError, match="not a readable"):
        D.load(tmp_path / "text.npz")
    D.save(tmp_path / "good.npz", _ds())
    raw = (tmp_path / "good.npz").read_bytes()
    (tmp_path / "trunc.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(D.DatasetFormatError, match="trunc.npz"):
        D.load(tmp_path / "trunc.npz")
    arrays = _fields(_ds())
    arrays["schema"] = np.array([{"evil": 1}], dtype=object)
    _write_npz(tmp_path / "pickled.npz", **arrays)
    with pytest.raises(D.DatasetFormatError, match="field 'schema'"):
        D.load(tmp_path / "pickled.npz")
    arrays = _fields(_ds())
    arrays["version"] = np.array([1, 2])
    _write_npz(tmp_path / "vec.npz", **arrays)
    with pytest.raises(D.DatasetFormatError, match="field 'version'"):
        D.load(tmp_path / "vec.npz")
    assert zipfile.is_zipfile(tmp_path / "good.npz")


def test_nan_state_is_rejected():
    ds = _ds()
    ds.next_states[2, 4] = np.nan
    with pytest.raises(D.DatasetFormatError, match="'next_states': contains NaN"):
        D.validate(ds)


def test_save_refuses_invalid_dataset(tmp_path):
    ds = _ds()._replace(actions=np.zeros((12, 3), np.float32))
    with pytest.raises(D.DatasetFormatError, match="'actions'"):
        D.save(tmp_path / "x.npz", ds)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("name", ["zrange", "flow_x", "flow_y", "vel_x", "vel_y"])
def test_a_deck_channel_round_trips_and_an_older_file_reads_nan(tmp_path, name):
    assert name in D.OPTIONAL_FIELDS
    ds = _ds()._replace(**{name: np.linspace(0.003, 0.8, 12).astype(np.float32)})
    D.save(tmp_path / "z.npz", ds)
    back = D.load(tmp_path / "z.npz")
    np.testing.assert_array_equal(getattr(back, name), getattr(ds, name))
    assert back.fingerprint() == ds.fingerprint() != _ds().fingerprint()
    # a file written before the field existed: no deck, NaN; its fingerprint is unchanged
    old = {k: v for k, v in _fields(_ds()).items() if k != name}
    _write_npz(tmp_path / "old.npz", **old)
    got = D.load(tmp_path / "old.npz")
    assert getattr(got, name).dtype == np.float32 and np.all(np.isnan(getattr(got, name)))
    assert got.fingerprint() == _ds().fingerprint()
    made = D.make_dataset(np.zeros((2, 9)), np.zeros((2, 4)), np.zeros((2, 9)), 0)
    assert getattr(made, name).shape == (2,) and np.all(np.isnan(getattr(made, name)))
    with pytest.raises(D.DatasetFormatError, match=f"field '{name}'"):
        D.validate(ds._replace(**{name: np.zeros(12, np.float64)}))
