"""Visual checks of a flight: a GIF/MP4 from MuJoCo's renderer and a plot of the logged signals.

Rendering needs an OpenGL context without a display: ``MUJOCO_GL=egl`` (set by ``sim/__init__``
on headless machines when unset) or ``osmesa`` (``apt-get install -y libosmesa6``). Without one,
:func:`render_flight` raises :class:`RenderUnavailable` saying what to install; the plot needs only
matplotlib.
"""

from __future__ import annotations

import os

import numpy as np

from sim import constants
from sim.config import SimConfig
from sim.episode import rest_height


class RenderUnavailable(RuntimeError):
    """No OpenGL context for MuJoCo's renderer."""


def flight_arrays(traj, flight: int = 0) -> dict[str, np.ndarray]:
    """One flight's valid rows of a flight runner's trajectory
    (:class:`mbrl_jax.experiment.flights.Trajectory`) as numpy arrays."""
    n = int(np.asarray(traj.num_steps)[flight])
    pick = lambda x: np.asarray(x)[:n, flight]  # noqa: E731
    return {
        "time": pick(traj.time),
        "obs": pick(traj.obs),
        "actions": pick(traj.actions),
        "applied_pwm": pick(traj.applied_pwm),
        "pos": pick(traj.pos),
        "quat": pick(traj.quat),
        "vbat": pick(traj.vbat),
        "reason": int(np.asarray(traj.reason)[flight]),
    }


def render_flight(
    pos,
    quat,
    path: str,
    cfg: SimConfig | None = None,
    fps: float = 25.0,
    camera: str = "chase",
    size: tuple[int, int] = (320, 240),
) -> str:
    """Renders poses ``pos [T, 3]``, ``quat [T, 4]`` (one frame each) to ``path`` (.gif or .mp4).

    MP4 needs ``imageio-ffmpeg``; without it the file is written as GIF next to ``path``.
    Returns the path written.
    """
    import imageio.v2 as imageio
    import mujoco

    from sim.mujoco_model import load_model

    cfg = SimConfig() if cfg is None else cfg
    model = load_model(cfg)
    model.vis.global_.offwidth, model.vis.global_.offheight = max(size[0], 640), max(size[1], 480)
    data = mujoco.MjData(model)
    ids = constants.resolve_ids(model)
    try:
        renderer = mujoco.Renderer(model, height=size[1], width=size[0])
    except Exception as e:  # no GL context: say how to get one
        raise RenderUnavailable(
            f"MuJoCo could not open an OpenGL context (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}): "
            f"{e}. Set MUJOCO_GL=egl (libegl1) or MUJOCO_GL=osmesa (apt-get install -y libosmesa6) "
            "before importing mujoco."
        ) from e
    frames = []
    a = ids.root_qpos
    for p, q in zip(np.asarray(pos), np.asarray(quat), strict=True):
        data.qpos[a : a + 3], data.qpos[a + 3 : a + 7] = p, q
        mujoco.mj_forward(model, data)
        renderer.update_scene(data, camera=camera)
        frames.append(renderer.render().copy())
    renderer.close()
    if path.endswith(".mp4"):
        try:
            imageio.mimsave(path, frames, fps=fps)
            return path
        except Exception:  # imageio-ffmpeg missing
            path = path[:-4] + ".gif"
    imageio.mimsave(path, frames, duration=1.0 / fps, loop=0)
    return path


def plot_flight(flight: dict[str, np.ndarray], path: str, title: str = "") -> str:
    """PNG of attitude (deg), body rates (deg/s), accelerations, true height and PWMs over time.

    ``flight`` as returned by :func:`flight_arrays`; the height panel (true COM height above
    rest, with the liftoff threshold of :mod:`sim.episode`) needs ``pos``, optional ``cfg``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, obs = flight["time"], flight["obs"]
    cfg = flight.get("cfg") or SimConfig()
    fig, axes = plt.subplots(5, 1, figsize=(8, 11), sharex=True)
    for ax, sl, names, unit in (
        (axes[0], slice(3, 6), ("roll", "pitch", "yaw"), "deg"),
        (axes[1], slice(0, 3), ("wx", "wy", "wz"), "deg/s"),
        (axes[2], slice(6, 9), ("ax", "ay", "az"), "m/s²"),
    ):
        for i, name in zip(range(sl.start, sl.stop), names, strict=True):
            ax.plot(t, obs[:, i], label=name)
        ax.set_ylabel(unit)
        ax.legend(loc="upper left", ncol=3, fontsize=8)
        ax.grid(alpha=0.3)
    if "pos" in flight:
        axes[3].plot(t, 100 * (np.asarray(flight["pos"])[:, 2] - rest_height(cfg)), label="height")
        axes[3].axhline(100 * cfg.liftoff_height, color="k", ls="--", lw=0.8, label="liftoff")
        axes[3].legend(loc="upper left", ncol=2, fontsize=8)
    axes[3].set_ylabel("height (cm)")
    axes[3].grid(alpha=0.3)
    for i in range(4):
        axes[4].step(t, flight["actions"][:, i], where="post", label=f"m{i + 1}")
    axes[4].set_ylabel("PWM")
    axes[4].set_xlabel("time (s)")
    axes[4].legend(loc="upper left", ncol=4, fontsize=8)
    axes[4].grid(alpha=0.3)
    reason = constants.REASONS[flight["reason"]]
    fig.suptitle(f"{title} ({len(t)} steps, {t[-1] if len(t) else 0:.2f} s, ended: {reason})")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
