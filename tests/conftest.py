"""Suite-wide settings, applied before any test module starts JAX.

The tests compile with XLA's CPU backend at optimisation level 2
(``--xla_backend_optimization_level=2``; XLA's default is 3): the same HLO programs, the same
results within every test's tolerance, and about half the compile time (a sampled-propagation
rollout of ``tests/planning/test_propagation.py``: ~3 s instead of ~6-9 s on the 2-core CI
machine), which is most of the suite's time. The generated code runs as fast as at the default
(the MPC step of ``tests/hardware/test_mpc.py``: 2.6 vs 3.2 ms), so the real-time hardware tests
keep their deadlines; level 0 compiles no faster than 2 and runs that step 6x slower (19 ms, a
missed deadline at 50 Hz). Benchmarks, ``scripts/learn.py`` and every run outside the tests keep
XLA's defaults. ``MBRL_TEST_XLA_OPT=default`` runs the suite at the default level; subprocesses
the tests start inherit the setting (:func:`xla_flags`). Compiled programs are shared through
a persistent XLA cache for the run (below).
"""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile

_OPT = "--xla_backend_optimization_level=2"
if os.environ.get("MBRL_TEST_XLA_OPT", "") != "default" and _OPT not in os.environ.get(
    "XLA_FLAGS", ""
):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_OPT}".strip()

# One persistent XLA compilation cache for the run: the controller makes a fresh folder (removed
# at exit), its xdist workers and every subprocess a test starts (scripts/learn.py, fly.py, the
# benchmarks' --quick runs) inherit it, so a program compiled once (the same tiny learn loop
# flown by several tests) is loaded from disk after that. The cache key is the program and its
# compile options, so what runs is what would have been compiled. MBRL_TEST_XLA_CACHE=off runs
# without it; a JAX_COMPILATION_CACHE_DIR already set is used as it is.
if os.environ.get("MBRL_TEST_XLA_CACHE", "") != "off" and not os.environ.get("PYTEST_XDIST_WORKER"):
    if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
        _cache = tempfile.mkdtemp(prefix="mbrl_jax_test_xla_cache_")
        os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
        atexit.register(shutil.rmtree, _cache, ignore_errors=True)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")

# pytest-xdist workers share the machine: on a GPU each takes memory as it needs it instead of
# XLA's default 75% of the card per process
if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

# what a test hands a subprocess that needs its own flags: these plus its own
XLA_FLAGS = os.environ.get("XLA_FLAGS", "")


def xla_flags(*extra: str) -> str:
    """The suite's ``XLA_FLAGS`` with ``extra`` appended (e.g. a virtual device count)."""
    return " ".join([XLA_FLAGS, *extra]).strip()


ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def fly_command(uri: str, tmp_path, *overrides: str) -> tuple[list[str], dict[str, str]]:
    """``scripts/fly.py hardware=sim_udp`` at ``uri``, its flight logs, TOC cache and hydra
    folder under ``tmp_path``, then ``overrides``: the command line and its environment (CPU,
    headless figures, unbuffered output) for ``subprocess``."""
    cmd = [
        sys.executable, os.path.join(ROOT, "scripts", "fly.py"), "hardware=sim_udp",
        f"hardware.uri={uri}", f"hardware.log_dir={tmp_path / 'logs'}",
        f"hardware.toc_cache_dir={tmp_path / 'toc'}", f"hydra.run.dir={tmp_path / 'hydra'}",
        "hydra.output_subdir=null", *overrides,
    ]  # fmt: skip
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1"}
    return cmd, env


try:  # the suite's order over pytest-xdist workers (tests/phases.py); absent xdist, serial
    from tests import phases as _phases
except ImportError:  # pragma: no cover - pytest-xdist is a dev dependency
    _phases = None

if _phases is not None:

    def pytest_xdist_make_scheduler(config, log):
        return _phases.make_scheduler(config, log)

    def pytest_xdist_auto_num_workers(config):
        return _phases.auto_workers(config)
