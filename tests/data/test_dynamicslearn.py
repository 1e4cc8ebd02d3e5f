"""The importer of the authors' cf.csv logs: order and units, flights, gaps, history check."""

import csv
import os

import numpy as np
import pytest

from mbrl_jax.data import dataset as D
from mbrl_jax.data.dynamicslearn import import_csv, read_columns
from mbrl_jax.data.history import stack_history

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
REAL = os.path.join(ROOT, "benchmarks", "data", "crazyflie_real_flights_train.csv")

FILE_STATE = ["omegax", "omegay", "omegaz", "pitch", "roll", "yaw", "linax", "linay", "linaz"]
PWM = ["m1pwm", "m2pwm", "m3pwm", "m4pwm"]


def _header():
    """The real file's column layout (first step's z accel named ``linyz``)."""
    first = [("linyz" if s == "linaz" else s) + "_0tx" for s in FILE_STATE]
    h = [""] + first + [p + "_0tu" for p in PWM]
    h += [("linyz" if s == "linaz" else s) + "_0dx" for s in FILE_STATE]
    h += ["timesteps", "objective vals", "flight times"]
    for k in (1, 2, 3):
        h += [s + f"_{k}tx" for s in FILE_STATE]
    for k in (1, 2, 3):
        h += [p + f"_{k}tu" for p in PWM]
    return h + [s + "_1fx" for s in FILE_STATE] + ["term", "vbat"]


def _write(path, segments, vbat_mv=4000.0):
    """Writes flights given as lists of segments; each segment a list of (state, pwm) steps in
    the file's order; the clock jumps 3 periods (120 ms) between segments of one flight."""
    header = _header()
    rows = []
    for flight in segments:
        clock = -40.0
        for si, seg in enumerate(flight):
            if si:
                clock += 80.0  # with the usual 40: two periods missing
            states = [s for s, _ in seg]
            nxt = states[1:] + [np.asarray(states[-1]) + 0.5]
            for i, (s, _a) in enumerate(seg):
                clock += 40.0
                r = {"": len(rows)}
                for j, st in enumerate(FILE_STATE):
                    r[("linyz" if st == "linaz" else st) + "_0tx"] = s[j]
                    r[st + "_1fx"] = nxt[i][j]
                    r[("linyz" if st == "linaz" else st) + "_0dx"] = nxt[i][j] - s[j]
                    for k in (1, 2, 3):
                        # the file's k-th history step is s_{t-k+1} (the first repeats s_t)
                        r[st + f"_{k}tx"] = states[max(i - k + 1, 0)][j]
                for j, p in enumerate(PWM):
                    for k in range(4):  # _0tu and _1tu are a_t, _2tu a_{t-1}, _3tu a_{t-2}
                        r[p + f"_{k}tu"] = seg[max(i - max(k - 1, 0), 0)][1][j]
                r.update({"timesteps": 40.0, "objective vals": "", "flight times": clock})
                r.update({"term": 0.0, "vbat": vbat_mv})
                rows.append([r[c] for c in header])
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)


def _steps(n, start, rng):
    out = []
    for i in range(n):
        s = rng.normal(size=9)
        s[8] += 9.8
        s[0] = start + i  # omega x identifies the step
        out.append((s, 256.0 * rng.integers(100, 200, size=4)))
    return out


@pytest.fixture
def synthetic(tmp_path):
    rng = np.random.default_rng(0)
    flights = [[_steps(4, 0, rng), _steps(3, 100, rng)], [_steps(5, 200, rng)]]
    path = tmp_path / "cf.csv"
    _write(path, flights)
    return path, flights


def test_synthetic_file_order_units_flights_and_gap(synthetic):
    path, flights = synthetic
    ds, rep = import_csv(path)
    assert len(ds) == 12 and ds.num_flights == 2
    assert (rep.rows, rep.flights, rep.gaps, rep.segments, rep.missing_steps) == (12, 2, 1, 3, 2)
    np.testing.assert_array_equal(ds.flight_ids, [0] * 7 + [1] * 5)
    # the gap: the clock moved 3 periods, so step 3 is followed by step 6
    np.testing.assert_array_equal(ds.steps, [0, 1, 2, 3, 6, 7, 8, 0, 1, 2, 3, 4])
    s, a = flights[0][0][1]
    # file order pitch, roll -> the project's roll, pitch; everything else in place
    np.testing.assert_allclose(ds.states[1, D.ROLL], s[4], rtol=1e-6)
    np.testing.assert_allclose(ds.states[1, D.PITCH], s[3], rtol=1e-6)
    np.testing.assert_allclose(ds.states[1, [0, 1, 2, 5, 6, 7, 8]], s[[0, 1, 2, 5, 6, 7, 8]])
    np.testing.assert_array_equal(ds.actions[1], a)
    np.testing.assert_allclose(ds.vbat, 4.0)  # mV -> V
    np.testing.assert_allclose(ds.timestamps[:3], [0.0, 0.04, 0.08])


def test_no_history_across_the_gap(synthetic):
    path, _ = synthetic
    ds, _ = import_csv(path)
    st = stack_history(ds, 2)
    # inputs: flight 0 steps 1-3 and 7-8 (not 6: its predecessor is missing), flight 1 steps 1-4
    np.testing.assert_array_equal(st.rows, [1, 2, 3, 5, 6, 8, 9, 10, 11])
    assert np.all(st.states[:, 1, 0] == st.states[:, 0, 0] - 1)  # omega x counts the steps


def test_history_columns_checked(synthetic):
    path, _ = synthetic
    _, rep = import_csv(path)
    assert rep.history_agreement["state_1tx"] == 1.0 and rep.history_agreement["state_2tx"] == 1.0
    assert rep.history_agreement["state_3tx"] == 1.0 and rep.history_agreement["action_2tu"] == 1.0
    assert "history columns equal" in rep.format()


def test_bad_files_name_the_problem(tmp_path, synthetic):
    path, _ = synthetic
    cols = read_columns(path)
    header = list(cols)
    bad = tmp_path / "missing.csv"
    with open(bad, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([h for h in header if h != "roll_1fx"])
        w.writerow(["1"] * (len(header) - 1))
    with pytest.raises(D.DatasetFormatError, match="column 'roll_1fx' missing"):
        import_csv(bad)
    text = open(path).read().splitlines()
    text[2] = text[2].replace(",4000.0", ",abc")
    bad2 = tmp_path / "nan.csv"
    bad2.write_text("\n".join(text))
    with pytest.raises(D.DatasetFormatError, match="column 'vbat', line 3: not a number"):
        import_csv(bad2)


def test_first_flights_of_the_real_file(tmp_path):
    with open(REAL) as f:
        lines = [next(f) for _ in range(121)]
    short = tmp_path / "first.csv"
    short.write_text("".join(lines))
    ds, rep = import_csv(short)
    assert len(ds) == 120 and rep.flights == ds.num_flights >= 3
    # consecutive steps link: a row's next state is the next step's state
    order = np.lexsort((ds.steps, ds.flight_ids))
    f, st = ds.flight_ids[order], ds.steps[order]
    linked = (f[1:] == f[:-1]) & (st[1:] == st[:-1] + 1)
    np.testing.assert_allclose(
        ds.next_states[order[:-1][linked]], ds.states[order[1:][linked]], atol=1e-4
    )
    assert 3.5 < ds.vbat.min() and ds.vbat.max() < 4.3  # a 1S LiPo, in volts
    assert np.all(np.abs(ds.states[:, D.ACCEL][:, 2] - 9.8) < 6.0)  # z reads +g at rest
    D.save(tmp_path / "first.npz", ds)
    back = D.load(tmp_path / "first.npz")
    assert back.fingerprint() == ds.fingerprint()


def test_whole_real_file():
    ds, rep = import_csv(REAL)
    assert (len(ds), rep.flights) == (2992, 128)
    assert 80 <= rep.gaps <= 110  # "about a hundred places" (README)
    assert rep.history_agreement["state_1tx"] == 1.0  # _1tx repeats _0tx
    assert 0.5 < rep.history_agreement["state_2tx"] < 0.95


def test_real_pitch_is_nose_up_against_the_gyro():
    """The real Crazyflie's ``stabilizer.pitch`` falls while its gyro's y (body frame, positive
    nose down) is positive, and its roll rises with the gyro's x: the sign convention of
    :data:`mbrl_jax.data.dataset.PITCH_SIGN`, imported as logged (no flip), and the one the
    simulated log follows (tests/sim/test_sensors.py). Measured: pitch -0.95 (slope -1.09), roll
    +0.94 (slope +1.13)."""
    ds, _ = import_csv(REAL)
    dt = 1.0 / 25.0
    got = {}
    for angle, rate in ((D.ROLL, 0), (D.PITCH, 1)):
        d = ds.next_states[:, angle] - ds.states[:, angle]
        w = 0.5 * (ds.states[:, rate] + ds.next_states[:, rate]) * dt  # the step's mean rate
        got[angle] = (np.corrcoef(d, w)[0, 1], float(d @ w / (w @ w)))
    assert got[D.ROLL][0] > 0.9 and 0.8 < got[D.ROLL][1] < 1.4, got
    assert got[D.PITCH][0] < -0.9 and -1.4 < got[D.PITCH][1] < -0.8, got
    assert D.PITCH_SIGN == -1.0  # logged pitch = -(ZYX pitch, positive nose down)
