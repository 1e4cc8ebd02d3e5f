"""``scripts/fly.py`` as a process: SIGINT/SIGTERM stop the motors at once, kill -9 loses <= 100 ms.

The script is run with the unmodified cflib stack against the simulated Crazyflie
(``hardware=sim_udp``), exactly as a user would.
"""

import os
import signal
import subprocess
import sys
import time

import pytest

from mbrl_jax.hardware import flightlog
from sim import packets
from tests.hardware.conftest import ROOT, zero_since

PERIOD = 1 / 50.0
SLACK = 0.010


def _start(sim, tmp_path, flight_s=6.0):
    log_dir = str(tmp_path / "logs")
    cmd = [
        sys.executable,
        os.path.join(ROOT, "scripts", "fly.py"),
        "hardware=sim_udp",
        f"hardware.uri={sim.uri}",
        "fly.controller=pd",
        "fly.flights=1",
        f"hardware.max_flight_s={flight_s}",
        f"hardware.log_dir={log_dir}",
        "hardware.link_timeout_s=0.3",
        "hardware.max_missed_deadlines=10",
        f"hydra.run.dir={tmp_path / 'hydra'}",
        "hydra.output_subdir=null",
    ]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    journal = flightlog.journal_path(log_dir, 0)
    t_end = time.monotonic() + 60.0
    while time.monotonic() < t_end and proc.poll() is None:  # in the air for ~1 s
        if os.path.exists(journal) and len(flightlog.read_flight(journal).steps["step"]) >= 50:
            return proc, journal
        time.sleep(0.05)
    out = proc.communicate(timeout=10)[0] if proc.poll() is not None else ""
    proc.kill()
    raise AssertionError(f"fly.py did not take off:\n{out[-3000:]}")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_motors_within_one_period(sim, tmp_path, sig):
    proc, journal = _start(sim, tmp_path)
    t_sig = time.monotonic()
    proc.send_signal(sig)
    out = proc.communicate(timeout=20)[0]
    assert proc.returncode == 1, out
    assert "SIGNAL" in out and sig.name in out, out
    t_zero = zero_since(sim.rows(), t_sig)
    assert t_zero - t_sig < PERIOD + SLACK, (t_zero - t_sig, out)
    fl = flightlog.read_flight(journal)
    assert fl.stop["reason"] == "SIGNAL" and not fl.truncated


def test_kill9_loses_at_most_100ms_and_the_firmware_stops(sim, tmp_path):
    proc, journal = _start(sim, tmp_path)
    time.sleep(0.3)
    t_kill = time.monotonic()
    proc.kill()
    proc.communicate(timeout=10)
    fl = flightlog.read_flight(journal)
    last = fl.steps["t_send"][-1]
    assert t_kill - last <= 0.1, f"journal ends {1e3 * (t_kill - last):.0f} ms before the kill"
    assert fl.stop is None  # no chance to write it
    assert len(flightlog.flight_to_dataset(fl)) > 50  # and it still exports
    # the process could not stop the motors: the firmware app's watchdog does
    time.sleep(0.3)
    rows = sim.rows()
    t_zero = zero_since(rows, t_kill)
    assert [r for r in rows if r[0] == t_zero][0][2] == "watchdog"
    assert t_zero - t_kill < packets.APP_WATCHDOG_MS / 1e3 + PERIOD + SLACK
