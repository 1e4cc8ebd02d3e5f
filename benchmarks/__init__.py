"""Benchmarks of mbrl_jax: each module is a script run from the repository root as
``python -m benchmarks.<name> ...``; :mod:`benchmarks.common` holds what they share (timing,
device names, JSON records, tables) and :mod:`benchmarks.workload` the planner workload W.
Results with the device name go to ``benchmarks/RESULTS.md``."""
