"""Compiled CasADi functions, cached on disk, and a fast way to call them.

CasADi's SX virtual machine is fine for a few calls; a Gauss-Newton solve
over 10^4-10^5 frames calls the per-frame derivatives a few dozen times, so
they are generated as C, compiled once with the system's C compiler into
``$SPINEDESIGN_CACHE`` (default ``~/.cache/spinedesign``), keyed by a hash of
the generated source, and loaded with ``casadi.external``. Without a compiler
the virtual machine is used, which gives the same numbers, only slower.

Calls go through CasADi's ``FunctionBuffer``: inputs and outputs are numpy
arrays handed over by pointer, with no copy into CasADi's DM type (that copy
alone takes longer than the evaluation).
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


def cache_dir() -> Path:
    return Path(os.environ.get("SPINEDESIGN_CACHE", Path.home() / ".cache" / "spinedesign"))


def compiled(function):
    """``function`` (a CasADi SX Function) compiled to C and loaded, or the
    function itself when no C compiler works."""
    import casadi as ca

    compiler = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if compiler is None or os.environ.get("SPINEDESIGN_NO_COMPILE"):
        return function
    with tempfile.TemporaryDirectory() as tmp:
        name = function.name()
        source = Path(tmp) / f"{name}.c"
        gen = ca.CodeGenerator(f"{name}.c")
        gen.add(function)
        gen.generate(tmp + os.sep)
        text = source.read_bytes()
        key = hashlib.sha1(text + compiler.encode()).hexdigest()[:16]
        target = cache_dir() / f"{name}_{key}.so"
        if not target.exists():
            partial = target.with_suffix(f".{os.getpid()}.tmp")
            cmd = [compiler, "-O2", "-shared", "-fPIC", str(source), "-o", str(partial)]
            try:
                target.parent.mkdir(parents=True, exist_ok=True)
                proc = subprocess.run(cmd, capture_output=True, text=True)
                if proc.returncode != 0:
                    log.info("C compiler failed (%s); using CasADi's virtual machine", proc.stderr.strip()[:200])
                    return function
                os.replace(partial, target)  # atomic: concurrent runs never load half a file
            except OSError as exc:
                log.info("cannot compile into %s (%s); using CasADi's virtual machine", target.parent, exc)
                return function
    return ca.external(function.name(), str(target))


class BufferCall:
    """Evaluate a CasADi function on numpy arrays without copies.

    Inputs must be float64 C-contiguous arrays whose size matches the
    function's (CasADi is column-major, so a row-major (T, k) array is a
    (k, T) CasADi matrix). Outputs are returned as row-major arrays of shape
    ``(n_cols, n_rows)`` of the CasADi result.
    """

    def __init__(self, function):
        self.function = function
        self.buffer, self.call = function.buffer()
        self.out = [np.zeros((function.size2_out(i), function.size1_out(i))) for i in range(function.n_out())]
        for i, o in enumerate(self.out):
            self.buffer.set_res(i, memoryview(o))
        self._keep: list[np.ndarray] = []

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        self._keep = [np.ascontiguousarray(a, dtype=float) for a in args]
        for i, a in enumerate(self._keep):
            self.buffer.set_arg(i, memoryview(a.reshape(-1)))
        self.call()
        return self.out
