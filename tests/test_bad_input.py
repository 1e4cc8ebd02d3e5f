"""Bad input everywhere: each is one clear line naming what is wrong, and nothing whole is lost.

Damaged ``.npz`` datasets, checkpoints of another model or half written, journals cut or
damaged mid-record, random and mutated log payloads at the host's decoder, and out-of-range or
mistyped values in every config group. The simulated Crazyflie's side (packets over UDP) and a
URI that does not answer are in ``tests/hardware/test_bad_input_link.py`` (they need cflib).
"""

import os
import subprocess
import sys

import jax
import numpy as np
import pytest
from hydra.errors import ConfigCompositionException
from omegaconf.errors import ValidationError

from mbrl_jax import config as config_lib
from mbrl_jax.data import dataset as D
from mbrl_jax.hardware import flightlog
from mbrl_jax.models.dynamics import DynamicsSpec, make_dynamics
from mbrl_jax.training.checkpoint import CheckpointError, CheckpointManager, abstract_normalizer
from sim import packets

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _one_line(e: BaseException, *words: str) -> str:
    text = str(e)
    assert "\n" not in text and "Traceback" not in text, text
    for w in words:
        assert w in text, (w, text)
    return text


# --------------------------------------------------------------------------------------------
# datasets


@pytest.fixture(scope="module")
def saved_dataset(tmp_path_factory):
    rng = np.random.default_rng(0)
    n = 40
    states, actions = rng.normal(size=(n, 9)), rng.uniform(0, 6e4, (n, 4))
    ds = D.make_dataset(states, actions, rng.normal(size=(n, 9)), 0)
    path = tmp_path_factory.mktemp("npz") / "ok.npz"
    D.save(path, ds)
    return ds, path.read_bytes()


def _load_or_error(path, ds) -> str:
    """'error' for a clear DatasetFormatError, 'same' for bitwise-identical data; else fails."""
    try:
        got = D.load(path)
    except D.DatasetFormatError as e:
        _one_line(e, str(path))
        return "error"
    assert got.fingerprint() == ds.fingerprint(), "damaged file loaded as other data"
    return "same"


def test_truncated_npz_at_any_length_is_one_clear_error(tmp_path, saved_dataset):
    ds, raw = saved_dataset
    path = tmp_path / "cut.npz"
    outcomes = set()
    for cut in np.linspace(0, len(raw) - 1, 80).astype(int):
        path.write_bytes(raw[:cut])
        outcomes.add(_load_or_error(path, ds))
    assert outcomes == {"error"}


def test_bit_flipped_npz_is_one_clear_error_or_the_same_data(tmp_path, saved_dataset):
    """A flip in zip metadata the reader does not use (timestamps, extra fields) loads the same
    data; every other flip is caught (zip CRC, .npy header, schema) with one line."""
    ds, raw = saved_dataset
    rng = np.random.default_rng(1)
    path = tmp_path / "flip.npz"
    outcomes = []
    for _ in range(400):
        b = bytearray(raw)
        b[rng.integers(len(b))] ^= 1 << int(rng.integers(8))
        path.write_bytes(bytes(b))
        outcomes.append(_load_or_error(path, ds))
    assert outcomes.count("error") > 300  # the data bytes dominate the file


# --------------------------------------------------------------------------------------------
# checkpoints

SPEC = DynamicsSpec(num_members=2, hidden=(16, 16), history=2)


def _save_steps(directory, steps, spec=SPEC):
    params = make_dynamics(spec).init(jax.random.key(0))
    norm = jax.tree.map(lambda s: np.ones(s.shape, np.float32), abstract_normalizer(spec))
    with CheckpointManager(directory) as cm:
        for s in steps:
            cm.save(s, params=params, normalizer=norm, spec=spec)
    return params


def test_checkpoint_of_another_model_is_refused_before_reading(tmp_path):
    _save_steps(tmp_path, [0])
    other = DynamicsSpec(num_members=3, hidden=(32, 32), history=2)
    with CheckpointManager(tmp_path, create=False) as cm:
        with pytest.raises(CheckpointError) as e:
            cm.restore(spec=other)
        _one_line(e.value, "checkpoint of another model", "num_members 2 (config: 3)", "hidden")
        assert cm.restore(spec=SPEC).spec == SPEC  # the matching model restores


def test_arrays_of_another_shape_than_their_spec_are_named(tmp_path):
    """A step whose 'meta' spec was edited (or copied from another run) names the first array
    that does not fit, on one line, instead of orbax's pages of TensorStore detail."""
    import json

    _save_steps(tmp_path, [0])
    meta_file = next((tmp_path / "0" / "meta").iterdir())
    meta = json.loads(meta_file.read_text())
    meta["spec"]["num_members"] = 5
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError) as e:
        CheckpointManager(tmp_path, create=False).restore(0)
    _one_line(e.value, "'state' array params.", "has shape (2,", "needs (5,")


def test_half_written_checkpoints_are_one_clear_error_and_the_rest_restores(tmp_path):
    params = _save_steps(tmp_path, [0, 1, 2])
    import shutil

    shutil.rmtree(tmp_path / "1" / "state")  # a copy that stopped before the arrays
    for root, _, files in os.walk(tmp_path / "2" / "state"):  # every data file cut short
        for name in files:
            p = os.path.join(root, name)
            with open(p, "r+b") as f:
                f.truncate(os.path.getsize(p) // 2)
    cm = CheckpointManager(tmp_path, create=False)
    for step in (1, 2):
        with pytest.raises(CheckpointError) as e:
            cm.restore(step)
        _one_line(e.value, f"{step}: damaged or incompatible 'state' item")
    ok = cm.restore(0)
    assert all(
        np.array_equal(a, b)
        for a, b in zip(jax.tree.leaves(ok.params), jax.tree.leaves(params), strict=True)
    )


# --------------------------------------------------------------------------------------------
# flight journals


def _rec(k):
    state = np.arange(9, dtype=np.float32) + k
    p = np.full(4, 36352.0, np.float32)
    t, fl = 0.01 * k, flightlog.FLAG_NEW_SAMPLE
    return flightlog.StepRecord(k, k + 1, k, 1, fl, t, t, t, state, 3.9, p, p, p)


def _journal(path, n=12):
    """Writes ``n`` steps + a stop event; returns each frame's end offset (header end first)."""
    w = flightlog.FlightLogWriter(str(path), {"flight_id": 7}, 0.05)
    ends = [os.path.getsize(path)]
    for k in range(n):
        w.step(_rec(k))
        ends.append(os.path.getsize(path))
    w.event(event="stop", reason="COMPLETED", message="done")
    ends.append(os.path.getsize(path))
    w.close()
    return ends


def test_journal_cut_anywhere_keeps_every_whole_record(tmp_path):
    src = tmp_path / "flight_0007.mbrlog"
    ends = _journal(src)
    raw = src.read_bytes()
    cut_path = tmp_path / "cut.mbrlog"
    for cut in range(ends[0], len(raw) + 1):
        cut_path.write_bytes(raw[:cut])
        fl = flightlog.read_flight(str(cut_path))
        whole = sum(e <= cut for e in ends[1:])  # frames (12 steps, then the event) before the cut
        assert len(fl.steps["step"]) == min(whole, 12), cut
        assert list(fl.steps["step"]) == list(range(min(whole, 12)))
        assert len(fl.events) == int(whole == 13)
        assert fl.truncated == (cut not in ends) and fl.damaged == 0
    assert len(flightlog.flight_to_dataset(flightlog.read_flight(str(cut_path)))) == 11


def test_journal_damaged_inside_loses_only_the_damaged_record(tmp_path):
    src = tmp_path / "flight_0007.mbrlog"
    ends = _journal(src)
    raw = bytearray(src.read_bytes())
    rng = np.random.default_rng(0)
    for k in (0, 5, 11):  # a flipped bit in step k's frame: head, payload or CRC
        b = bytearray(raw)
        at = int(rng.integers(ends[k], ends[k + 1]))
        b[at] ^= 1 << int(rng.integers(8))
        path = tmp_path / f"flip{k}.mbrlog"
        path.write_bytes(bytes(b))
        fl = flightlog.read_flight(str(path))
        assert list(fl.steps["step"]) == [i for i in range(12) if i != k], (k, at)
        assert fl.damaged == 1 and not fl.truncated and fl.stop["reason"] == "COMPLETED"


@pytest.mark.parametrize("cut", [0, 5, 8, 11, 30])
def test_journal_cut_in_its_header_is_one_clear_error(tmp_path, cut):
    src = tmp_path / "flight_0007.mbrlog"
    _journal(src, 2)
    path = tmp_path / "h.mbrlog"
    path.write_bytes(src.read_bytes()[:cut])
    with pytest.raises(D.DatasetFormatError) as e:
        flightlog.read_flight(str(path))
    _one_line(e.value, str(path), "journal")


# --------------------------------------------------------------------------------------------
# packets at the host


def test_host_log_decoder_survives_10000_random_and_mutated_payloads():
    pytest.importorskip("cflib")
    from benchmarks import packet_fuzz

    r = packet_fuzz.fuzz_host(packet_fuzz.host_payloads(10_000, seed=0))
    assert r["crash"] == 0, r["first_crash"]
    assert r["nonfinite"] == 0  # no NaN/inf sample reaches the loop
    assert r["packet_error"] > 1000 and r["cflib_dropped"] > 1000 and r["accepted"] > 2000, r


def test_decoder_refuses_damaged_samples_with_one_line():
    vals = {v.name: 1.0 for v in packets.APP_BLOCK}
    vals.update({"mbrl.seq": 3, "mbrl.pwm": 0x01020304})
    assert packets.decode_app_block(vals).seq == 3
    for name, v, words in [
        ("stabilizer.roll", float("nan"), "'stabilizer.roll' is nan"),
        ("acc.z", float("inf"), "'acc.z' is inf"),
        ("pm.vbat", float("nan"), "'pm.vbat' is nan"),
        ("mbrl.seq", 70000, "not a 16-bit"),
        ("gyro.x", "1.0", "not a number"),
    ]:
        with pytest.raises(packets.PacketError) as e:
            packets.decode_app_block({**vals, name: v})
        _one_line(e.value, words)
    with pytest.raises(packets.PacketError) as e:
        packets.decode_app_block({k: x for k, x in vals.items() if k != "gyro.y"})
    _one_line(e.value, "lacks 'gyro.y'")
    for size in (0, 6, 8, 30):
        with pytest.raises(packets.PacketError):
            packets.decode_command(bytes(size))
        with pytest.raises(packets.PacketError):
            packets.decode_app_payload(bytes(size if size != 26 else 25))


# --------------------------------------------------------------------------------------------
# config: every group, out of range and mistyped

OUT_OF_RANGE = [
    ("vehicle.equilibrium_pwm=[36000,36000,36000]", "vehicle.equilibrium_pwm"),
    ("vehicle.equilibrium_pwm=[36000,36000,36000,70000]", "vehicle.equilibrium_pwm"),
    (
        "vehicle=crazyflie vehicle.equilibrium_pwm=[36000,36000,36000,61000]",
        "vehicle.equilibrium_pwm",
    ),
    ("vehicle.sigma=0", "vehicle.sigma"),
    ("vehicle.pwm_min=50000 vehicle.pwm_max=40000", "vehicle.pwm_min/pwm_max"),
    ("vehicle.angle_limit_deg=120", "vehicle.angle_limit_deg"),
    ("model.num_members=0", "model.num_members"),
    ("model.hidden=[64,0]", "model.hidden"),
    ("train.lr=-1", "train.lr"),
    ("train.val_fraction=1.5", "train.val_fraction"),
    ("planner.horizon=0", "planner.horizon"),
    ("planner.num_samples=0", "planner.num_samples"),
    ("planner.sigma=-5", "planner.sigma"),
    ("planner.propagation=ts2", "planner.propagation"),
    ("planner=cem planner.num_elites=5000", "planner.num_elites"),
    ("planner=mppi planner.beta=0", "planner.beta"),
    ("cost.angle_weight=-1", "cost.angle_weight"),
    ("cost.action_scale=0", "cost.action_scale"),
    ("planner.offset_rate=1.5", "planner.offset_rate"),
    ("planner.offset_rate=0.2 planner.backend=pallas", "planner.offset_rate"),
    ("planner.stale_predict=true planner.backend=pallas", "planner.stale_predict"),
    ("control.hz=0", "control.hz"),
    ("control.hz=60", "control.hz / sim.physics_hz"),
    ("sim.mass=0", "sim.mass"),
    ("sim.obs_drop_prob=2", "sim: drop probabilities"),
    ("sim.gyro_lpf_hz=400", "sim.gyro_lpf_hz"),
    ("sim.battery_v_empty=5", "sim.battery_v_empty"),
    ("hardware.control_hz=500", "hardware.control_hz"),
    ("hardware.uri=robot", "hardware.uri"),
    ("hardware.max_height_m=-1", "hardware.max_height_m"),
    ("experiment.flights_per_rollout=0", "experiment.flights_per_rollout"),
    ("experiment.keep_checkpoints=0", "experiment.keep_checkpoints"),
    ("seed=-1", "seed"),
    ("takeoff.kp=-300", "takeoff.kp"),
    ("takeoff.kd=nan", "takeoff.kd"),
    ("takeoff.kp=300 takeoff.torque_limit=0", "takeoff.torque_limit"),
    ("explore.kp=-150", "explore.kp"),
    ("explore.collective=inf", "explore.collective"),
    ("explore.max_s=-1", "explore.max_s"),
    ("explore.torque_limit=0", "explore.torque_limit"),
]

MISTYPED = [
    "vehicle.sigma=wide",
    "vehicle.nope=1",
    "model.num_members=two",
    "train.epochs=1.5",
    "planner.horizon=abc",
    "cost.angle_weight=heavy",
    "control.hz=fast",
    "sim.physics_hz=high",
    "hardware.max_flight_s=long",
    "experiment.num_rollouts=many",
    "seed=x",
    "planner.nope=1",
    "takeoff.kp=stiff",
    "explore.nope=1",
]


@pytest.mark.parametrize("override,field", OUT_OF_RANGE)
def test_out_of_range_values_of_every_group_are_refused(override, field):
    dcfg = config_lib.compose(override.split())
    with pytest.raises(config_lib.ConfigError) as e:
        config_lib.freeze(dcfg)
    _one_line(e.value, field)


@pytest.mark.parametrize("override", MISTYPED)
def test_mistyped_values_of_every_group_stop_composition(override):
    with pytest.raises((ConfigCompositionException, ValidationError)):
        config_lib.freeze(config_lib.compose([override]))


@pytest.mark.parametrize(
    "overrides",
    [[], ["experiment=paper"], ["experiment=tiny"], ["planner=cem"], ["planner=mppi"]]
    + [[f"control={c}"] for c in ("25hz", "50hz", "75hz", "100hz")]
    + [[f"vehicle={v}"] for v in ("crazyflie", "sim_udp")],
)
def test_every_shipped_config_passes_validation(overrides):
    config_lib.freeze(config_lib.compose(overrides))


def test_learn_py_stops_before_any_work_with_one_line(tmp_path):
    run_dir = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, os.path.join(ROOT, "scripts", "learn.py"), "planner.horizon=0",
         f"hydra.run.dir={run_dir}"],
        capture_output=True, text=True, cwd=tmp_path, timeout=300,
        env={**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": ROOT},
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert proc.stderr.strip().splitlines() == ["config error: planner.horizon=0: must be >= 1"]
    made = sorted(p.name for p in run_dir.iterdir()) if run_dir.exists() else []
    assert set(made) <= {".hydra", "learn.log"}, made  # hydra's own files, no experiment output
