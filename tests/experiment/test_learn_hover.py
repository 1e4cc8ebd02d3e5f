"""In-process tests of :class:`mbrl_jax.experiment.learn_hover.Experiment` (the tiny config)."""

from __future__ import annotations

import json
import os

import pytest

from mbrl_jax.config import compose, freeze
from mbrl_jax.experiment.learn_hover import Experiment


def test_stop_request_alone_stops_at_the_next_rollout_with_earlier_ones_committed(tmp_path, capsys):
    # a Ctrl-C whose KeyboardInterrupt Python dropped (raised inside a weakref callback) leaves
    # only the handler's flag: the run must still stop, at the next check, with rollout 0 saved
    # train.progress on: the run's progress=False must still hide the epochs' bar
    cfg = freeze(compose(["experiment=tiny", "experiment.plots=false", "train.progress=true"]))
    polls = []

    def stop_requested():
        polls.append(len(polls))
        return len(polls) >= 3  # 1: before rollout 0, 2: before its training, 3: before rollout 1

    exp = Experiment(cfg, str(tmp_path))
    with pytest.raises(KeyboardInterrupt):
        exp.run(progress=False, stop_requested=stop_requested)
    assert len(polls) == 3
    with open(os.path.join(tmp_path, "progress.json")) as f:
        assert json.load(f)["rollout"] == 0
    captured = capsys.readouterr()
    out = captured.out
    assert "interrupted: rollouts 0..0 are saved" in out and "resume=true" in out
    assert "train:" not in captured.err + out
    assert exp.ckpt.all_steps() == [0]
