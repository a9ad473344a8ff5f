"""The benchmarks' shared timer (imported by the scripts beside it)."""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np


def best_of(fn: Callable[[], Any], repeat: int) -> tuple[float, Any]:
    """The best wall time of ``repeat`` calls of ``fn`` (seconds) and the last call's value."""
    best, value = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        value = fn()
        best = min(best, time.perf_counter() - t)
    return best, value
