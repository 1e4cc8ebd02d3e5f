"""Suite-wide settings, applied before any test module starts JAX.

The tests compile with XLA's CPU backend at LLVM optimisation level 0
(``--xla_backend_optimization_level=0``): the same HLO programs, the same results within every
test's tolerance, at a fraction of the compile time of the default level (a sampled-propagation
rollout: 3 s instead of 15 s; ``tests/planning/test_propagation.py``: 103 s instead of 209 s on the
2-core CI machine). Most of the suite's time is compiles of small programs that then run for
milliseconds, so generated-code speed does not matter here; the real-time hardware tests keep
their deadlines at this level. Benchmarks, ``scripts/learn.py`` and every run outside the tests
keep XLA's defaults. ``MBRL_TEST_XLA_OPT=default`` runs the suite at the default level, and
subprocesses the tests start inherit the setting (:data:`XLA_FLAGS`).
"""

from __future__ import annotations

import os

_O0 = "--xla_backend_optimization_level=0"
if os.environ.get("MBRL_TEST_XLA_OPT", "") != "default" and _O0 not in os.environ.get(
    "XLA_FLAGS", ""
):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_O0}".strip()

# what a test hands a subprocess that needs its own flags: these plus its own
XLA_FLAGS = os.environ.get("XLA_FLAGS", "")


def xla_flags(*extra: str) -> str:
    """The suite's ``XLA_FLAGS`` with ``extra`` appended (e.g. a virtual device count)."""
    return " ".join([XLA_FLAGS, *extra]).strip()
