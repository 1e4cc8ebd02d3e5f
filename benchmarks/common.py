"""What the benchmarks share: timing, device names, JSON records and plain-text tables.

Every benchmark prints one JSON line per measurement (``emit``) and a short closing table
(``table``); numbers are printed, never asserted.
"""

from __future__ import annotations

import json
import os
import platform
import re
import time
from collections.abc import Callable, Sequence

import numpy as np


def timeit(fn: Callable, reps: int, warmup: int = 2, budget_s: float = 1e9, min_reps: int = 3):
    """Per-call wall times in ms (``[reps']`` array) of ``fn()``, which must block until its
    result is ready. Stops early once ``budget_s`` seconds are spent and at least ``min_reps``
    calls are timed."""
    for _ in range(warmup):
        fn()
    out, start = [], time.perf_counter()
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
        if time.perf_counter() - start > budget_s and len(out) >= min_reps:
            break
    return np.asarray(out)


def cpu_name() -> str:
    """The CPU's model name and core count, e.g. ``Intel(R) Xeon(R) Processor (2 cores)``."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return f"{line.split(':', 1)[1].strip()} ({os.cpu_count()} cores)"
    except OSError:
        pass
    return f"{platform.processor() or 'cpu'} ({os.cpu_count()} cores)"


def device_name() -> str:
    """``platform: kind`` of JAX's first device, e.g. ``gpu: NVIDIA H100 80GB HBM3``; on a CPU
    ``cpu: <processor> x<cores>``."""
    import jax

    d = jax.devices()[0]
    if d.platform == "cpu":
        return f"cpu: {platform.processor() or platform.machine()} x{os.cpu_count()}"
    return f"{d.platform}: {d.device_kind}"


def emit(line: dict, path: str | None = None) -> dict:
    """Prints ``line`` as one JSON line (flushed) and appends it to ``path`` when given."""
    text = json.dumps(line)
    print(text, flush=True)
    if path:
        with open(path, "a") as f:
            f.write(text + "\n")
    return line


def table(rows: Sequence[dict], columns: Sequence[tuple[str, str, str]]) -> str:
    """A fixed-width text table of ``rows``. ``columns``: ``(key, header, spec)`` with ``spec``
    a format spec that starts with an alignment and a width (``"<18"``, ``">9.3f"``); a row
    without the key, or with ``None``, shows ``-`` there."""

    def width(spec):
        return re.match(r"[<>^]?(\d+)", spec).group(1)

    def cell(value, spec):
        if value is None:
            return f"{'-':>{width(spec)}}"
        return f"{value:{spec}}"

    lines = ["".join(f"{h:{spec[0]}{width(spec)}}" for _, h, spec in columns)]
    lines += ["".join(cell(r.get(k), spec) for k, _, spec in columns) for r in rows]
    return "\n".join(lines)
