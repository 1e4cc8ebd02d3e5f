"""Figures of the learning experiment, after the paper's (Lambert et al. 2019, figs. 5, 6, 10).

Each function writes one PNG and returns its path; matplotlib runs headless (Agg).
"""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mbrl_jax.data.dataset import PITCH, ROLL, STATE_NAMES, TransitionDataset  # noqa: E402
from mbrl_jax.experiment.report import RolloutRow  # noqa: E402


def learning_curve(rows: list[RolloutRow], path: str, time_cap_s: float | None = None) -> str:
    """Mean ± std flight time per rollout (the paper's fig. 5)."""
    r = np.array([x.rollout for x in rows])
    m = np.array([x.mean_time_ms for x in rows]) / 1000
    s = np.array([x.std_time_ms for x in rows]) / 1000
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(r, m, "o-", label="mean of flights")
    ax.fill_between(r, m - s, m + s, alpha=0.25, label="± std")
    if time_cap_s:
        ax.axhline(time_cap_s, color="k", ls="--", lw=0.8, label="time cap")
    ax.set_xlabel("rollout (0 = random actions)")
    ax.set_ylabel("flight time (s)")
    ax.set_title("Learning curve")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def shown_rollouts(rollouts, first: int = 4) -> list[int]:
    """The rollouts :func:`pitch_rollouts` draws: all of them up to ``first``, else the first
    ``first - 1`` and the last."""
    rs = sorted(set(rollouts))
    return rs if len(rs) <= first else rs[: first - 1] + rs[-1:]


def pitch_rollouts(
    ds: TransitionDataset, flight_rollout: dict[int, int], control_hz: float, path: str, first=4
) -> str:
    """Pitch over time of every flight in the first rollouts (the paper's fig. 6) and the last.

    With more than ``first`` rollouts the panels are the first ``first - 1`` and the last one
    (where a run ends up, which the paper's figure leaves out); see :func:`shown_rollouts`."""
    rollouts = shown_rollouts(flight_rollout.values(), first)
    fig, axes = plt.subplots(1, max(len(rollouts), 1), figsize=(3.2 * max(len(rollouts), 1), 3),
                             sharey=True, squeeze=False)  # fmt: skip
    for ax, r in zip(axes[0], rollouts, strict=False):
        for fid in [f for f, rr in flight_rollout.items() if rr == r]:
            sel = ds.flight_ids == fid
            if not np.any(sel):
                continue
            t = ds.steps[sel] / control_hz
            ax.plot(t, ds.states[sel, PITCH], lw=0.8)
        ax.set_title("random actions" if r == 0 else f"rollout {r}", fontsize=9)
        ax.set_xlabel("time (s)")
        ax.axhline(40, color="r", lw=0.5, ls=":")
        ax.axhline(-40, color="r", lw=0.5, ls=":")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("pitch (deg, + nose up)")
    return _save(fig, path)


def time_vs_points(rows: list[RolloutRow], path: str, label: str = "") -> str:
    """Mean flight time against log trained points (the paper's appendix fig. 10)."""
    fig, ax = plt.subplots(figsize=(5, 3.5))
    pts = [(x.trained_points, x.mean_time_ms / 1000) for x in rows if x.trained_points > 0]
    if pts:
        p, t = np.array(pts).T
        ax.semilogx(p, t, "o-", label=label or None)
    ax.set_xlabel("trained points (log)")
    ax.set_ylabel("mean flight time (s)")
    ax.grid(alpha=0.3, which="both")
    if label and pts:
        ax.legend(fontsize=8)
    return _save(fig, path)


DEFAULT_DIMS = (ROLL, PITCH, 0, 1)  # the prediction figure's state dims


def predictions(
    truth: np.ndarray,
    one_step: np.ndarray,
    multi_step: list[tuple[int, np.ndarray]],
    control_hz: float,
    path: str,
    dims=DEFAULT_DIMS,
    names=STATE_NAMES,
) -> str:
    """One-step and multi-step model predictions against the simulated flight.

    Args:
      truth: ``[L, S]`` logged states of one flight (``S`` = 9, or more with predicted channels).
      one_step: ``[L, S]`` one-step predictions aligned with ``truth`` (NaN where no history).
      multi_step: ``[(start index, [k, S] open-loop prediction of steps start+1..start+k)]``.
      dims / names: the state dims to plot and the name of every state dim.
    """
    t = np.arange(len(truth)) / control_hz
    fig, axes = plt.subplots(len(dims), 1, figsize=(8, 2.0 * len(dims)), sharex=True)
    for ax, d in zip(np.atleast_1d(axes), dims, strict=True):
        ax.plot(t, truth[:, d], "k", lw=1.2, label="simulated Crazyflie")
        ax.plot(t, one_step[:, d], "C0", lw=0.9, label="one-step prediction")
        for i, (start, traj) in enumerate(multi_step):
            tt = (start + 1 + np.arange(len(traj))) / control_hz
            ax.plot(
                tt,
                traj[:, d],
                "C3",
                lw=1.0,
                label=f"{len(traj)}-step prediction" if i == 0 else None,
            )
        ax.set_ylabel(names[d])
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize=7, loc="upper left", ncol=3)
    np.atleast_1d(axes)[-1].set_xlabel("time (s)")
    return _save(fig, path)


def sweep_time_vs_points(series: dict[str, list[RolloutRow]], path: str) -> str:
    """Mean flight time against log trained points, one line per run (e.g. per frequency)."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, rows in sorted(series.items()):
        pts = [(x.trained_points, x.mean_time_ms / 1000) for x in rows if x.trained_points > 0]
        if pts:
            p, t = np.array(pts).T
            ax.semilogx(p, t, "o-", label=name)
    ax.set_xlabel("trained points (log)")
    ax.set_ylabel("mean flight time (s)")
    ax.grid(alpha=0.3, which="both")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    return _save(fig, path)


def _save(fig, path: str) -> str:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
