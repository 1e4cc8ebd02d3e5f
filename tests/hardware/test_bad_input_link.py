"""Bad input on the link: URIs that do not answer, and fuzzed packets at the simulated Crazyflie.

The robot side must never apply a command that was not a well-formed 7-byte app packet, and must
keep answering (``benchmarks/packet_fuzz.py`` runs the 10,000-datagram version).
"""

import os
import socket
import subprocess
import sys
import time

import pytest

from benchmarks import packet_fuzz
from mbrl_jax.hardware.link import ANSWER_TIMEOUT_S, CrazyflieLink, LinkError
from tests.hardware.conftest import ROOT, SimServer


def _refused_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.fixture
def silent_port():
    """A bound UDP port that never answers (a robot that is off)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    yield s.getsockname()[1]
    s.close()


def _connect_error(uri: str, timeout: float = 20.0) -> tuple[str, float]:
    t0 = time.monotonic()
    with pytest.raises(LinkError) as e:
        CrazyflieLink(uri, connect_timeout_s=timeout).open()
    text = str(e.value)
    assert "\n" not in text and "Traceback" not in text, text
    return text, time.monotonic() - t0


def test_a_silent_uri_fails_within_the_answer_timeout(silent_port):
    text, took = _connect_error(f"udp://127.0.0.1:{silent_port}")
    assert "no answer within 5 s" in text
    assert took < ANSWER_TIMEOUT_S + 3.0  # not the 20 s connect (TOC download) timeout


@pytest.mark.parametrize(
    "uri,words",
    [
        ("udp://127.0.0.1:{port}", "Connection refused"),
        ("radio://0/80/2M/E7E7E7E7E7", "could not connect to radio://"),
        ("usb://0", "could not connect to usb://0"),
    ],
)
def test_unreachable_uris_are_one_line_errors(uri, words):
    text, took = _connect_error(uri.format(port=_refused_port()))
    assert words in text and took < ANSWER_TIMEOUT_S + 3.0, (text, took)


def test_fly_py_reports_a_silent_uri_in_one_line(tmp_path, silent_port):
    proc = subprocess.run(
        [sys.executable, os.path.join(ROOT, "scripts", "fly.py"), "hardware=sim_udp",
         f"hardware.uri=udp://127.0.0.1:{silent_port}", "fly.controller=hover",
         f"hardware.log_dir={tmp_path}/logs", f"hydra.run.dir={tmp_path}/hydra"],
        capture_output=True, text=True, timeout=180, cwd=tmp_path,
        env={**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": ROOT},
    )  # fmt: skip
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 1 and "LinkError: could not connect" in last, proc.stderr[-2000:]
    assert "no answer within" in last


@pytest.fixture
def servers(tmp_path):
    started = []

    def start(i):
        started.append(SimServer(str(tmp_path / f"sim{i}"), max_seconds=600))
        return started[-1]

    yield start
    for s in started:
        s.stop()


def test_fuzzed_packets_never_apply_a_malformed_command(servers):
    """2,000 datagrams (seeded) of random and mutated packets: every PWM change the firmware
    app applied is one a well-formed command asked for, nothing else moves the motors, and every
    echo came back (a crash would be counted and the fuzz resumed on a fresh server)."""
    r = packet_fuzz.fuzz_robot(servers, packet_fuzz.robot_packets(2000, seed=3))
    assert r["malformed"] > 1000 and r["well_formed_commands"] > 300, r
    assert r["applied_changes"] > 100, r  # commands did reach the motors: the audit saw them
    assert r["applied_not_sent"] == 0 and r["applied_other_source"] == 0, r["first_bad"]


def test_a_short_log_start_packet_does_not_kill_the_simulated_crazyflie(servers):
    log_ctl = (5 << 4) | (3 << 2) | 1
    create_block_1 = bytes([log_ctl, 6, 1])  # CREATE_BLOCK_V2, id 1, no variables
    short_start = bytes([log_ctl, 3, 1])  # START_LOGGING without its period byte
    r = packet_fuzz.fuzz_robot(servers, [create_block_1, short_start], echo_every=1)
    assert r["crashes"] == 0, r["crash_list"]
