"""The figures' choices (what a figure shows), not their pixels."""

from mbrl_jax.experiment.plots import shown_rollouts


def test_pitch_figure_shows_the_first_rollouts_and_the_last():
    # a run of 12 rollouts: the paper's first panels, then where the run ended up
    assert shown_rollouts([5, 0, 11, 3, 1, 2, 2, 7], first=4) == [0, 1, 2, 11]
    assert shown_rollouts(range(6)) == [0, 1, 2, 5]
    # up to `first` rollouts: every one, in order
    assert shown_rollouts([3, 0, 1, 1, 2]) == [0, 1, 2, 3]
    assert shown_rollouts([0]) == [0] and shown_rollouts([]) == []
