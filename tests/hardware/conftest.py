"""Fixtures: the simulated Crazyflie (``sim/udp_crazyflie.py`` on the C physics) as a subprocess.

Every server binds a free port on 127.0.0.1 (``--port 0``), records the PWMs it applies, and
exits by itself (``--idle-exit``, ``--max-seconds``); teardown also terminates it. Tests talk to
it through the real cflib stack only.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip("cflib")

from mbrl_jax.hardware.config import HardwareConfig  # noqa: E402
from mbrl_jax.hardware.link import CrazyflieLink  # noqa: E402
from sim.udp_crazyflie import FAULT_PARAMS, NEVER, read_record  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SIM_EQ = (37376.0,) * 4  # conf/hardware/sim_udp.yaml


class SimServer:
    def __init__(self, workdir: str, *args: str, max_seconds: float = 240.0):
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
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=self.log, stderr=subprocess.STDOUT)
        t_end = time.monotonic() + 90.0  # the C physics jit-compiles its sensor model at start
        while not os.path.exists(port_file):
            if self.proc.poll() is not None or time.monotonic() > t_end:
                self.stop()
                with open(self.log.name) as f:
                    raise RuntimeError(f"sim server did not start:\n{f.read()[-3000:]}")
            time.sleep(0.05)
        with open(port_file) as f:
            self.port = int(f.read())
        self.uri = f"udp://127.0.0.1:{self.port}"

    def rows(self):
        return read_record(self.record)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self.log.close()


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """One simulated Crazyflie (app firmware, auto-armed) shared by a test module."""
    server = SimServer(str(tmp_path_factory.mktemp("sim")))
    yield server
    server.stop()


def make_cfg(server: SimServer, tmp_path, **overrides) -> HardwareConfig:
    base = dict(
        uri=server.uri,
        control_hz=50.0,
        max_flight_s=2.0,
        log_dir=str(tmp_path / "logs"),
        reset_param="sim.reset",
        equilibrium_pwm=SIM_EQ,
        connect_timeout_s=15.0,
        toc_cache_dir=str(tmp_path / "toc"),
        # generous for a loaded 2-core CI machine (defaults: 0.1 s, 5)
        link_timeout_s=0.3,
        max_missed_deadlines=10,
    )
    return dataclasses.replace(HardwareConfig(), **{**base, **overrides})


def open_link(cfg: HardwareConfig) -> CrazyflieLink:
    link = CrazyflieLink(cfg.uri, cfg.command_mode, cfg.arm, cfg.connect_timeout_s)
    return link.open()


def set_faults(link: CrazyflieLink, **faults) -> None:
    """Writes every ``sim.*`` fault param (unnamed ones to "off") and waits for the echoes."""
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


def zero_since(rows, t_from: float) -> float:
    """Time from which the applied PWMs are zero for good (asserts they are zero at the end)."""
    after = [r for r in rows if r[0] >= t_from - 1.0]
    assert after and after[-1][1] == (0, 0, 0, 0), f"motors still commanded: {after[-1:]}"
    t_zero = after[-1][0]
    for t, pwm, _ in reversed(after):
        if pwm != (0, 0, 0, 0):
            break
        t_zero = t
    return t_zero
