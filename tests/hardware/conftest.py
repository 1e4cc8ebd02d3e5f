"""Fixtures: the simulated Crazyflie (``sim/udp_crazyflie.py`` on the C physics) as a subprocess.

The server is started by :class:`~mbrl_jax.hardware.sim_server.SimServer`: it binds a free port
on 127.0.0.1 (``--port 0``), records the PWMs it applies, and exits by itself (``--idle-exit``,
``--max-seconds``); teardown also terminates it. Tests talk to it through the real cflib stack
only, with that module's helpers (re-exported here) and :func:`zero_since`.
"""

from __future__ import annotations

import contextlib
import os
import time
import warnings

import pytest

pytest.importorskip("cflib")

from mbrl_jax.hardware.sim_server import (  # noqa: E402
    ROOT,
    SimServer,
    hardware_config,
    open_link,
    set_faults,
)

# what the test modules import from here; make_cfg(server, tmp_path, **overrides) is the
# launcher's hardware_config
make_cfg = hardware_config
__all__ = [
    "ROOT",
    "SimServer",
    "in_ci",
    "make_cfg",
    "open_link",
    "require_c_core",
    "set_faults",
    "deck_sim",
    "fitted_deck",
    "sim",
    "zero_since",
]


def in_ci() -> bool:
    """Whether this is a CI run (``CI=true``): missing tools fail there instead of skipping."""
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


def require_c_core(server: SimServer) -> None:
    """The simulated Crazyflie must run the app's C core; if it fell back to the Python stand-in,
    fail under CI and warn (visibly, in pytest's summary) elsewhere."""
    if server.runs_c_core:
        return
    if in_ci():
        server.stop()
        pytest.fail(f"the simulated Crazyflie does not run the C core: {server.core_note}")
    warnings.warn(
        f"hardware tests fly the PYTHON stand-in of the app: {server.core_note}", stacklevel=2
    )


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """One simulated Crazyflie (app firmware, auto-armed) shared by a test module."""
    server = SimServer(str(tmp_path_factory.mktemp("sim")))
    require_c_core(server)
    yield server
    server.stop()


def zero_since(rows, t_from: float) -> float:
    """Time from which the applied PWMs are zero for good (asserts they are zero at the end)."""
    after = [r for r in rows if r[0] >= t_from - 1.0 and not r[2].startswith("fault:")]
    assert after and after[-1][1] == (0, 0, 0, 0), f"motors still commanded: {after[-1:]}"
    t_zero = after[-1][0]
    for t, pwm, _ in reversed(after):
        if pwm != (0, 0, 0, 0):
            break
        t_zero = t
    return t_zero


@pytest.fixture(scope="module")
def deck_sim(tmp_path_factory):
    """A simulated Crazyflie with a Z-ranger v2 deck, shared by the module that uses it."""
    server = SimServer(str(tmp_path_factory.mktemp("deck_sim")), "--deck", "zranger2")
    require_c_core(server)
    yield server
    server.stop()


def _write_deck(cfg, value: int) -> int:
    """Sets the server's ``sim.deck`` to ``value`` (waits for the echo); returns the old one."""
    link = open_link(cfg)
    try:
        before = int(link.cf.param.get_value("sim.deck"))
        link.set_param("sim.deck", value)
        t_end = time.monotonic() + 5.0
        while link.cf.param.values["sim"]["deck"] != str(value):
            assert time.monotonic() < t_end, "sim.deck not echoed"
            time.sleep(0.01)
    finally:
        link.close()
    return before


@contextlib.contextmanager
def fitted_deck(server: SimServer, workdir, deck: str):
    """``server`` carries ``deck`` (``none``, ``zranger2``, ``flow2``) for the connections made
    inside the block (the sim-only ``sim.deck``, seen by the next connection), and its own deck
    again after it: a module's server serves a test that needs another deck."""
    from sim.udp_firmware import DECKS

    cfg = make_cfg(server, workdir)
    before = _write_deck(cfg, DECKS[deck])
    try:
        yield
    finally:
        _write_deck(cfg, before)
