"""numba's on-disk cache with damaged files (spinedesign.files.numba_cache):
a cut-short or garbled index or data file is a cache miss with one warning,
not a traceback on every later run (issue 21)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

KERNEL = textwrap.dedent('''
    import logging, sys
    logging.basicConfig(format="warning: %(message)s", level=logging.WARNING, stream=sys.stderr)
    from spinedesign.files import numba_cache
    numba_cache.install()
    from numba import njit

    @njit(cache=True)
    def triple(x):
        return 3.0 * x

    print(triple(2.0))
''')


def _run(folder: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(folder / "cache"), "PYTHONPATH": str(folder)}
    return subprocess.run([sys.executable, str(folder / "kernel_mod.py")], capture_output=True, text=True,
                          env=env, timeout=300)


@pytest.mark.parametrize("damage", ["garbled index", "truncated index", "truncated data", "garbled data"])
def test_a_damaged_cache_file_is_recompiled_with_one_warning(damage, tmp_path):
    (tmp_path / "kernel_mod.py").write_text(KERNEL)
    first = _run(tmp_path)
    assert first.returncode == 0 and first.stdout.strip() == "6.0", first.stderr
    suffix = ".nbi" if "index" in damage else ".nbc"
    files = sorted((tmp_path / "cache").rglob(f"*{suffix}"))
    assert files, sorted((tmp_path / "cache").rglob("*"))
    for f in files:
        data = f.read_bytes()
        f.write_bytes(data[: len(data) // 2] if "truncated" in damage else b"\x80\x04garbage" + os.urandom(64))
    again = _run(tmp_path)
    assert again.returncode == 0 and again.stdout.strip() == "6.0", again.stderr
    assert "Traceback" not in again.stderr
    warnings = [ln for ln in again.stderr.splitlines() if ln.startswith("warning: numba cache:")]
    assert len(warnings) == 1 and "was damaged" in warnings[0] and "recompiled" in warnings[0], again.stderr
    third = _run(tmp_path)  # the entry was rewritten: silent from now on
    assert third.returncode == 0 and third.stdout.strip() == "6.0" and not third.stderr.strip(), third.stderr
