"""One BLAS thread while the compiled kernels run in parallel.

The per-frame kernels (numba) and CasADi's mapped derivatives use both
cores; numpy's OpenBLAS threads then spin after each small matrix product
and take the core a kernel needs. Measured on the bundled study (2 cores):
the design search took 78.8 s with OpenBLAS's default threads and 46.4 s
with one, the same results to rounding. The searches and fits run under
:func:`one_blas_thread`, whichever entry point calls them.
"""

from __future__ import annotations

import functools
from typing import Callable, TypeVar

from threadpoolctl import threadpool_limits

F = TypeVar("F", bound=Callable)


def one_blas_thread(fn: F) -> F:
    """Run ``fn`` with BLAS limited to one thread (restored afterwards)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with threadpool_limits(limits=1, user_api="blas"):
            return fn(*args, **kwargs)

    return wrapper  # type: ignore[return-value]
