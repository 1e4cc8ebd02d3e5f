"""The host side of the simulated Crazyflie: :mod:`sim.udp_crazyflie` as a subprocess, and its link.

:class:`SimServer` starts ``python -m sim.udp_crazyflie`` on a free loopback port (``--port 0``,
handed back through ``--port-file``), records the PWMs it applies (``--record``, read back by
:meth:`SimServer.rows`), and lets it exit by itself (``--idle-exit``, ``--max-seconds``);
:meth:`SimServer.stop` also terminates it. :func:`hardware_config` is a
:class:`~mbrl_jax.hardware.config.HardwareConfig` for such a server (``conf/hardware/sim_udp.yaml``
with timings for a loaded 2-core machine), :func:`open_link` connects to it through the real cflib
stack, and :func:`set_faults` sets its injected faults through the sim-only parameters.

The fault-to-stop measurements read the server's record with :func:`injected_at` and
:func:`first_zero` and misbehave on the host with :class:`FaultyController`. They live here, not
among the test fixtures, because ``benchmarks/safety_latency.py`` measures with them too (and
:meth:`SimServer.rows_settled` waits with :func:`first_zero`).

The hardware tests (``tests/hardware/conftest.py``) and the hardware benchmarks
(``benchmarks/hardware_link.py``, ``safety_latency.py``, ``endurance.py``, ``packet_fuzz.py``)
use it::

    server = SimServer("/tmp/sim")
    try:
        cfg = hardware_config(server, "/tmp/run", control_hz=100.0)
        link = open_link(cfg)
        ...
    finally:
        server.stop()
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time

import numpy as np

from mbrl_jax.hardware.config import HardwareConfig
from mbrl_jax.hardware.link import CrazyflieLink
from mbrl_jax.hardware.pd import AttitudePD
from sim.udp_firmware import FAULT_PARAMS, NEVER
from sim.udp_server import read_record

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SIM_EQUILIBRIUM_PWM = (37376.0,) * 4  # conf/hardware/sim_udp.yaml
START_TIMEOUT_S = 90.0  # the C physics jit-compiles its sensor model at start


class SimServer:
    """One ``python -m sim.udp_crazyflie`` subprocess on a free port of 127.0.0.1.

    Args:
      workdir: created if missing; holds ``applied_pwm.csv`` (the record), ``port`` and
        ``server.log`` (the server's stdout and stderr).
      *args: further command-line arguments of the server (``--no-app``, ``--needs-arming``,
        fault flags).
      max_seconds: the server exits by itself after this long.
      env: extra environment variables of the server (e.g. ``MBRL_CORE_LIB``, the app core
        library to load: :mod:`sim.fw_core`).

    Attributes:
      port / uri: where it listens (``udp://127.0.0.1:<port>``).
      record: path of the applied-PWM record.
      proc: the :class:`subprocess.Popen`.
      core_note: the server's ``firmware core: ...`` line: the C core (and its library) or the
        Python stand-in (and why); ``""`` for ``--no-app``.

    Raises:
      RuntimeError: the server exited or did not listen within ``START_TIMEOUT_S`` (with the
        tail of its log).
    """

    def __init__(
        self,
        workdir: str,
        *args: str,
        max_seconds: float = 240.0,
        env: dict[str, str] | None = None,
    ):
        os.makedirs(workdir, exist_ok=True)
        self.record = os.path.join(workdir, "applied_pwm.csv")
        port_file = os.path.join(workdir, "port")
        self.log = open(os.path.join(workdir, "server.log"), "w")
        cmd = [
            sys.executable,
            "-m",
            "sim.udp_crazyflie",
            "--port",
            "0",
            "--port-file",
            port_file,
            "--record",
            self.record,
            "--idle-exit",
            "30",
            "--max-seconds",
            str(max_seconds),
            *args,
        ]
        self.proc = subprocess.Popen(
            cmd,
            cwd=ROOT,
            stdout=self.log,
            stderr=subprocess.STDOUT,
            env={**os.environ, **(env or {})},
        )
        t_end = time.monotonic() + START_TIMEOUT_S
        while not os.path.exists(port_file):
            if self.proc.poll() is not None or time.monotonic() > t_end:
                self.stop()
                with open(self.log.name) as f:
                    raise RuntimeError(f"sim server did not start:\n{f.read()[-3000:]}")
            time.sleep(0.05)
        with open(port_file) as f:
            self.port = int(f.read())
        self.uri = f"udp://127.0.0.1:{self.port}"
        self.core_note = self._core_note("--no-app" in args)

    def _core_note(self, no_app: bool) -> str:
        """The server's "firmware core: ..." line (which app core it runs), "" without an app."""
        if no_app:
            return ""
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end:
            with open(self.log.name) as f:
                for line in f:
                    if line.startswith("firmware core:"):
                        return line.strip()
            time.sleep(0.02)
        return "firmware core: unknown (no line in the server log)"

    @property
    def runs_c_core(self) -> bool:
        """Whether the server's app is the C core of ``firmware/mbrl_app`` built for the host."""
        return self.core_note.startswith("firmware core: C ")

    def rows(self) -> list[tuple[float, tuple[int, int, int, int], str]]:
        """The applied-PWM record so far: ``[(t_monotonic, (m1..m4), cause)]``."""
        return read_record(self.record)

    def rows_settled(self, t_from: float, timeout: float = 1.0):
        """:meth:`rows` once the motors reached zero at or after ``t_from`` (the host's stop may
        still be on its way when the caller returns from a flight), or after ``timeout``."""
        t_end = time.monotonic() + timeout
        while True:
            rows = self.rows()
            if first_zero(rows, t_from)[0] < float("inf") or time.monotonic() > t_end:
                return rows
            time.sleep(0.01)

    def stop(self) -> None:
        """SIGTERM, then SIGKILL after 5 s; closes the log. Safe to call twice."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self.log.close()


def hardware_config(server: SimServer, workdir: str | os.PathLike, **overrides) -> HardwareConfig:
    """A hardware config that flies ``server``: ``conf/hardware/sim_udp.yaml`` for its URI.

    Flight logs go to ``<workdir>/logs`` and cflib's TOC cache to ``<workdir>/toc``. The link
    timings are generous for a loaded 2-core machine (``link_timeout_s`` 0.3 s and
    ``max_missed_deadlines`` 10; defaults 0.1 s and 5); flights are 2 s at 50 Hz.

    Args:
      server: a started :class:`SimServer`.
      workdir: directory for the logs and the TOC cache.
      **overrides: any :class:`~mbrl_jax.hardware.config.HardwareConfig` field.
    """
    base = dict(
        uri=server.uri,
        control_hz=50.0,
        max_flight_s=2.0,
        log_dir=os.path.join(workdir, "logs"),
        reset_param="sim.reset",
        equilibrium_pwm=SIM_EQUILIBRIUM_PWM,
        connect_timeout_s=15.0,
        toc_cache_dir=os.path.join(workdir, "toc"),
        link_timeout_s=0.3,
        max_missed_deadlines=10,
    )
    return dataclasses.replace(HardwareConfig(), **{**base, **overrides})


def open_link(cfg: HardwareConfig, channels: tuple[str, ...] = ()) -> CrazyflieLink:
    """Opens a :class:`~mbrl_jax.hardware.link.CrazyflieLink` as ``cfg`` says, for a controller
    observing ``channels``, with no TOC cache (every connection downloads the TOCs;
    ``mbrl_jax.hardware.session.open_link`` uses one)."""
    link = CrazyflieLink(
        cfg.uri, cfg.command_mode, cfg.arm, cfg.connect_timeout_s,
        height_sensor=cfg.height_sensor, channels=tuple(channels),
    )  # fmt: skip
    return link.open()


def set_faults(link: CrazyflieLink, **faults) -> None:
    """Writes every ``sim.*`` fault param (unnamed ones to "off") and waits for the echoes.

    Args:
      link: an open link to the simulated Crazyflie.
      **faults: values by parameter name without ``sim.`` (``loss=20``, ``latencyMs=3``; units
        of :data:`~sim.udp_firmware.FAULT_PARAMS`).

    Raises:
      AssertionError: the values were not echoed back within 5 s.
    """
    values = {name: (NEVER if t == "uint16_t" else 0) for name, (_, t, _) in FAULT_PARAMS.items()}
    values.update({"sim.loss": 0, "sim.latencyMs": 0, "sim.stuckPwm": 0, "sim.vbatLowMv": 3000})
    values.update({f"sim.{k}": v for k, v in faults.items()})
    for name, v in values.items():
        link.set_param(name, v)
    t_end = time.monotonic() + 5.0
    while time.monotonic() < t_end:
        got = link.cf.param.values.get("sim", {})
        if all(got.get(n.split(".")[1]) == str(v) for n, v in values.items()):
            return
        time.sleep(0.01)
    raise AssertionError(f"fault params not echoed: {link.cf.param.values.get('sim')}")


# ---- fault-to-stop latency, measured on the robot's side ------------------------------------
HOST_FAULTS = ("exception", "nan", "range", "slow")


class FaultyController:
    """Host-side fault injection: attitude-PD hover whose ``at``-th ``act`` call on misbehaves.

    ``mode``: ``exception`` (raises), ``nan`` (returns a NaN PWM), ``range`` (returns 1e6),
    ``slow`` (sleeps ``slow_s`` before answering). ``t_inject`` is the ``time.monotonic()`` of
    the first misbehaving call (the same system-wide clock the simulated Crazyflie records on),
    ``None`` until then; :meth:`reset` clears it.
    """

    def __init__(
        self, mode: str, at: int = 10, equilibrium_pwm=SIM_EQUILIBRIUM_PWM, slow_s: float = 0.06
    ):
        if mode not in HOST_FAULTS:
            raise ValueError(f"fault mode {mode!r}: expected one of {HOST_FAULTS}")
        self.mode, self.at, self.slow_s = mode, at, slow_s
        self.pd = AttitudePD(tuple(equilibrium_pwm))
        self.reset()

    def reset(self) -> None:
        self.n, self.t_inject = 0, None
        self.pd.reset()

    def act(self, obs):
        self.n += 1
        if self.n < self.at:
            return self.pd.act(obs)
        if self.t_inject is None:
            self.t_inject = time.monotonic()
        if self.mode == "exception":
            raise RuntimeError("injected planner exception")
        if self.mode == "nan":
            return np.array([np.nan, 1.0, 1.0, 1.0])
        if self.mode == "range":
            return np.full(4, 1e6)
        time.sleep(self.slow_s)
        return self.pd.act(obs)


def injected_at(rows, name: str, after: float = -np.inf) -> float:
    """When the simulated Crazyflie injected fault ``name`` (its ``fault:<name>`` record row),
    the first one after ``after``.

    Raises:
      AssertionError: no such row (the fault never took effect).
    """
    times = [t for t, _, cause in rows if cause == "fault:" + name and t >= after]
    assert times, f"fault {name} was never injected after {after:.3f}"
    return times[0]


def first_zero(rows, t_from: float) -> tuple[float, str]:
    """The first moment from ``t_from`` on at which the applied PWMs are all zero (a zero
    command applied, the STOP latch, the watchdog's cut, ...) and the record's cause for it;
    ``(inf, "")`` if the motors never reached zero.

    The record holds every change of the applied PWMs, so motors already at zero at ``t_from``
    count as reaching zero at ``t_from``.
    """
    before = [r for r in rows if r[0] < t_from and not r[2].startswith("fault:")]
    if before and before[-1][1] == (0, 0, 0, 0):
        return t_from, before[-1][2]
    for t, pwm, cause in rows:
        if t >= t_from and pwm == (0, 0, 0, 0) and not cause.startswith("fault:"):
            return t, cause
    return float("inf"), ""
