"""Small helpers shared by the ``scripts/bench_*.py`` benchmarks: timing, machine facts, markdown tables."""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np


def timed(fn: Callable[[], Any], repeat: int = 1) -> tuple[float, float, Any]:
    """Median wall-clock and CPU (this thread) seconds of ``repeat`` calls of ``fn``, and its last result.

    CPU time is reported beside wall time because these machines are shared: other processes stretch the wall
    clock of a single-threaded call much more than its own CPU time.
    """
    wall, cpu = [], []
    out = None
    for _ in range(max(1, int(repeat))):
        t0, c0 = time.perf_counter(), time.thread_time()
        out = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
    return float(np.median(wall)), float(np.median(cpu)), out


def machine_info(**versions: str) -> dict[str, Any]:
    """Facts to store beside benchmark numbers: cores, load, Python and numpy versions (plus ``versions``)."""
    try:
        load = os.getloadavg()[0]
    except OSError:  # not available on every platform
        load = None
    return {"cpu_count": os.cpu_count(), "load_avg_1min": load, "python": platform.python_version(),
            "numpy": np.__version__, **versions}


def markdown_table(rows: Sequence[dict], cols: Sequence[tuple[str, str, str]], header: bool = True) -> str:
    """Rows as a markdown table; ``cols`` are ``(key, title, format)``; keys missing from the rows are skipped."""
    cols = [c for c in cols if rows and c[0] in rows[0]]
    lines = []
    if header:
        lines.append("| " + " | ".join(c[1] for c in cols) + " |")
        lines.append("|" + "---|" * len(cols))
    for r in rows:
        lines.append("| " + " | ".join(f.format(r[k]) for k, _, f in cols) + " |")
    return "\n".join(lines)
