"""``benchmarks/real_data.py``: the by-flight split, the baselines and the ``--quick`` output."""

from __future__ import annotations

import json

import numpy as np

from benchmarks import real_data as R
from mbrl_jax.data.dynamicslearn import import_csv
from mbrl_jax.models.dynamics import DynamicsSpec


def test_split_is_by_flight_and_seeded():
    ds, _ = import_csv(R.DATA)
    tr, te = R.split_flights(ds, 0.25, seed=0)
    assert set(tr.flight_ids).isdisjoint(te.flight_ids)
    assert (tr.num_flights, te.num_flights) == (96, 32) and len(tr) + len(te) == len(ds)
    tr2, te2 = R.split_flights(ds, 0.25, seed=0)
    np.testing.assert_array_equal(te.flight_ids, te2.flight_ids)
    assert set(R.split_flights(ds, 0.25, seed=1)[1].flight_ids) != set(te.flight_ids)


def test_open_loop_of_persistence_holds_the_state():
    ds, _ = import_csv(R.DATA)
    _, te = R.split_flights(ds, 0.25, seed=0)
    pred, true, starts = R.open_loop(R.persistence, te, DynamicsSpec())
    assert pred.shape == true.shape == (len(starts), R.HORIZON, 9) and len(starts) > 50
    np.testing.assert_array_equal(pred, np.broadcast_to(te.states[starts][:, None], pred.shape))
    # the logged truth k steps on is the state of the row k steps later in the same flight
    fut = R.future_rows(te, R.HORIZON)[starts]
    assert np.all(te.flight_ids[fut] == te.flight_ids[starts][:, None])
    assert np.all(te.steps[fut] == te.steps[starts][:, None] + np.arange(1, R.HORIZON + 1))


def test_quick_run_reports_every_predictor(tmp_path, capsys):
    fig, out = tmp_path / "fig.png", tmp_path / "lines.jsonl"
    lines = R.main(["--quick", "--figure", str(fig), "--out", str(out)])
    names = [ln["predictor"] for ln in lines]
    assert names == ["persistence", "ridge", "model:default", "model:paper"]
    for ln in lines:
        assert set(ln["nrmse"]) == {"wx", "wy", "wz", "roll", "pitch", "yaw", "ax", "ay", "az"}
        assert np.isfinite(ln["nrmse_mean"]) and ln["ol12_pitch"] > 0 and ln["ol12_roll"] > 0
        assert (ln["train_flights"], ln["test_flights"]) == (96, 32)
    by = {ln["predictor"]: ln for ln in lines}
    # predicting no change of the Euler angles can not beat the std of their change
    assert min(by["persistence"]["nrmse"][d] for d in ("roll", "pitch", "yaw")) >= 0.999
    assert by["ridge"]["nrmse_mean"] < by["persistence"]["nrmse_mean"]
    # the paper variant prunes with the authors' per-step thresholds, the default far less
    paper, default = by["model:paper"]["pruned"], by["model:default"]["pruned"]
    assert paper["euler_jumps"] > 100 and default["euler_jumps"] == 0
    assert by["model:default"]["num_train"] > by["model:paper"]["num_train"]
    assert fig.stat().st_size > 10_000
    assert [json.loads(x)["predictor"] for x in out.read_text().splitlines()] == names
    printed = capsys.readouterr().out
    assert "ridge" in printed and "p12" in printed
