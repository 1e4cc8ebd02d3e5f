"""The layers point one way: ``tests`` -> ``benchmarks`` -> ``mbrl_jax`` -> ``sim``.

``sim/`` (the simulated Crazyflie, and the wire codec it shares with the firmware) imports
nothing of the project above it; ``mbrl_jax`` (the library) imports neither the benchmarks nor
the tests; the benchmarks do not import the tests. Two checks: every import statement of every
module, parsed (this catches imports inside functions too), and every ``sim`` module imported
in a fresh interpreter, after which no ``mbrl_jax`` module may be loaded (this catches what a
``sim`` module pulls in through a third party).
"""

from __future__ import annotations

import ast
import os
import pkgutil
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# package -> the top-level packages of this repository it must not import
FORBIDDEN = {
    "sim": ("mbrl_jax", "benchmarks", "tests", "scripts"),
    "mbrl_jax": ("benchmarks", "tests", "scripts"),
    "benchmarks": ("tests", "scripts"),
}


def imported_modules(source: str, package: str) -> list[tuple[int, str]]:
    """Every module an ``import`` / ``from ... import`` statement of ``source`` names, absolute.

    Args:
      source: a module's text.
      package: the dotted package the module lives in (``mbrl_jax.hardware``), for relative
        imports.

    Returns:
      ``[(line, dotted name)]``, statements inside functions and classes included.
    """
    parts = package.split(".")
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = parts[: len(parts) - node.level + 1] if node.level else []
            out.append((node.lineno, ".".join(base + ([node.module] if node.module else []))))
    return out


def python_files(package: str) -> list[str]:
    """The ``.py`` files under ``<ROOT>/<package>``, sorted."""
    found = []
    for folder, _, files in os.walk(os.path.join(ROOT, package)):
        found += [os.path.join(folder, f) for f in files if f.endswith(".py")]
    return sorted(found)


def package_imports(package: str) -> list[tuple[str, int, str]]:
    """``[(file relative to ROOT, line, dotted name)]`` for every import under ``package``."""
    out = []
    for path in python_files(package):
        with open(path) as f:
            source = f.read()
        rel = os.path.relpath(path, ROOT)
        dotted = os.path.dirname(rel).replace(os.sep, ".")
        out += [(rel, line, name) for line, name in imported_modules(source, dotted)]
    return out


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_imports_point_down(package):
    found = package_imports(package)
    assert found, f"no imports found under {package}/"
    bad = [
        f"{path}:{line}: imports {name}"
        for path, line, name in found
        if name.split(".")[0] in FORBIDDEN[package]
    ]
    assert not bad, f"{package}/ imports a layer above it:\n" + "\n".join(bad)


def test_imported_modules_finds_every_kind_of_import():
    source = (
        "import os, numpy as np\n"
        "from sim.udp_server import read_record\n"
        "from . import config\n"
        "from ..data import dataset\n"
        "def f():\n"
        "    import mbrl_jax.hardware.link\n"
        "class C:\n"
        "    from benchmarks import linkstats\n"
    )
    assert imported_modules(source, "mbrl_jax.hardware") == [
        (1, "os"),
        (1, "numpy"),
        (2, "sim.udp_server"),
        (3, "mbrl_jax.hardware"),
        (4, "mbrl_jax.data"),
        (6, "mbrl_jax.hardware.link"),
        (8, "benchmarks"),
    ]


def test_sim_loads_no_mbrl_jax_module():
    import sim

    names = sorted(f"sim.{m.name}" for m in pkgutil.iter_modules(sim.__path__))
    assert "sim.packets" in names and "sim.udp_server" in names
    code = (
        "import importlib, sys\n"
        f"for name in {names!r}:\n"
        "    importlib.import_module(name)\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'mbrl_jax'))\n"
    )
    env = {**os.environ, "PYTHONPATH": ROOT, "JAX_PLATFORMS": "cpu"}
    p = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.strip().splitlines()[-1] == "[]", p.stdout
