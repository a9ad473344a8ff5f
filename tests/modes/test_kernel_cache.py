"""The compiled-kernel cache is verified: a library cut short, garbled,
without its checksum or with a wrong one is rebuilt with one warning (never
loaded: a truncated library is a bus error), and one that still cannot be
loaded leaves CasADi's virtual machine, with one warning and no traceback."""

from __future__ import annotations

import json
import logging
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from spinedesign.modes.design import _compiled
from spinedesign.modes.design._compiled import checksum_path, compiled, damage

ca = pytest.importorskip("casadi")
pytestmark = pytest.mark.skipif(shutil.which(os.environ.get("CC", "gcc")) is None and shutil.which("cc") is None,
                                reason="no C compiler")


def _function(name: str = "kernel_cache_probe"):
    x = ca.SX.sym("x", 3)
    return ca.Function(name, [x], [ca.vertcat(ca.sin(x[0]) * x[1], x[2] ** 2 + x[0], ca.exp(-x[1]))])


def _values(f) -> np.ndarray:
    return np.asarray(f(np.array([0.3, -1.2, 2.5]))).ravel()


def _replace(path: Path, data: bytes) -> None:
    """Write ``data`` as ``path`` through a new file: a library this process
    has loaded stays mapped whole (cutting it in place would crash the test)."""
    tmp = path.with_name(path.name + ".new")
    tmp.write_bytes(data)
    os.replace(tmp, path)


@pytest.fixture
def said():
    """The messages logged under ``spinedesign`` at INFO and above, by level
    (the command line's setup stops them propagating to pytest's caplog)."""
    records: list[logging.LogRecord] = []
    handler = logging.Handler(logging.INFO)
    handler.emit = records.append
    logger = logging.getLogger("spinedesign")
    level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    yield lambda least=logging.WARNING: [r.getMessage() for r in records if r.levelno >= least]
    logger.removeHandler(handler)
    logger.setLevel(level)


@pytest.fixture
def built(tmp_path, monkeypatch):
    """A pristine cache entry (library and checksum) built in its own folder."""
    monkeypatch.setenv("SPINEDESIGN_CACHE", str(tmp_path / "pristine"))
    monkeypatch.delenv("SPINEDESIGN_NO_COMPILE", raising=False)
    f = _function()
    loaded = compiled(f)
    libraries = list((tmp_path / "pristine").glob("*.so"))
    assert len(libraries) == 1 and loaded is not f
    assert damage(libraries[0]) is None
    return f, libraries[0]


def _copy_entry(library: Path, folder: Path) -> Path:
    folder.mkdir()
    shutil.copy(library, folder / library.name)
    shutil.copy(checksum_path(library), folder / checksum_path(library).name)
    return folder / library.name


def _damaged(kind: str, lib: Path) -> None:
    data = lib.read_bytes()
    if kind == "truncated":
        _replace(lib, data[: len(data) // 3])
    elif kind == "garbage":
        _replace(lib, np.random.default_rng(0).bytes(len(data)))
    elif kind == "no checksum":
        checksum_path(lib).unlink()
    elif kind == "wrong checksum":
        checksum_path(lib).write_text("0" * 64 + f"  {lib.name}\n")


@pytest.mark.parametrize("kind, reason", [("truncated", "checksum mismatch"), ("garbage", "checksum mismatch"),
                                          ("no checksum", "no checksum"), ("wrong checksum", "checksum mismatch")])
def test_a_damaged_entry_is_rebuilt_with_one_warning(built, tmp_path, monkeypatch, said, kind, reason):
    f, pristine = built
    lib = _copy_entry(pristine, tmp_path / "cache")  # its own path: this process has not loaded it
    _damaged(kind, lib)
    monkeypatch.setenv("SPINEDESIGN_CACHE", str(lib.parent))
    loaded = compiled(f)
    warnings = said()
    said_of = {"no checksum": "had no checksum (from an older spinedesign, or cut short)"}
    assert warnings == [f"kernel cache: {lib} {said_of.get(reason, f'was damaged ({reason})')}; rebuilt"]
    assert loaded is not f and isinstance(loaded, ca.Function)
    np.testing.assert_allclose(_values(loaded), _values(f), rtol=1e-14)
    assert lib.read_bytes() == pristine.read_bytes() and damage(lib) is None
    kept = sorted(p.name for p in lib.parent.iterdir() if not p.name.endswith(".lock"))  # locks stay, empty
    assert kept == sorted([lib.name, checksum_path(lib).name])


def test_a_verified_entry_is_loaded_silently(built, said):
    f, lib = built
    stamp = lib.stat().st_mtime_ns
    loaded = compiled(f)
    assert not said(logging.INFO) and loaded is not f and lib.stat().st_mtime_ns == stamp
    np.testing.assert_allclose(_values(loaded), _values(f), rtol=1e-14)


def test_a_forged_checksum_over_garbage_is_rebuilt(built, tmp_path, monkeypatch, said):
    """The checksum matches but the library does not load: built once more."""
    f, pristine = built
    lib = _copy_entry(pristine, tmp_path / "cache")
    _replace(lib, b"\x7fELF" + b"\0" * 4000)
    checksum_path(lib).write_text(f"{_compiled._sha256(lib)}  {lib.name}\n")
    monkeypatch.setenv("SPINEDESIGN_CACHE", str(lib.parent))
    loaded = compiled(f)
    [warning] = said()
    assert warning.startswith(f"kernel cache: {lib} was damaged (cannot be loaded: ") and warning.endswith("; rebuilt")
    assert "\n" not in warning and len(warning) < 400
    np.testing.assert_allclose(_values(loaded), _values(f), rtol=1e-14)


def test_a_library_that_never_loads_falls_back_on_the_virtual_machine(tmp_path, monkeypatch, said):
    """A compiler whose output does not load: the virtual machine, one warning."""
    fake = tmp_path / "fake-cc"
    fake.write_text("#!/bin/sh\nwhile [ $# -gt 1 ]; do shift; done\nhead -c 3000 /dev/urandom > \"$1\"\n")
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("CC", str(fake))
    monkeypatch.setenv("SPINEDESIGN_CACHE", str(tmp_path / "cache"))
    f = _function("kernel_cache_never")
    got = compiled(f)
    [warning] = said()
    assert "cannot be loaded (" in warning and warning.endswith("using CasADi's virtual machine (slower)")
    assert "\n" not in warning


def test_the_library_and_its_checksum_are_written_atomically(built):
    _, lib = built
    line = checksum_path(lib).read_text()
    assert line == f"{_compiled._sha256(lib)}  {lib.name}\n"  # sha256sum -c reads it
    assert not [p for p in lib.parent.iterdir() if p.name.startswith(".") and not p.name.endswith(".lock")]


def _untimed(path: Path):
    """design.json without its timings."""
    def strip(node):
        if isinstance(node, dict):
            return {k: strip(v) for k, v in node.items() if not k.endswith("seconds")}
        return [strip(v) for v in node] if isinstance(node, list) else node
    return strip(json.loads(path.read_text()))


@pytest.mark.slow
def test_a_design_fit_over_a_truncated_cache_rebuilds_it(tmp_path):
    """The whole program: truncate every cached library, fit again: exit 0,
    the same design, one warning line per library, no traceback."""
    env = {**os.environ, "SPINEDESIGN_CACHE": str(tmp_path / "cache")}
    env.pop("SPINEDESIGN_NO_COMPILE", None)
    # one structure: a handful of libraries to compile, truncate and rebuild, not a search's worth
    cmd = [sys.executable, "-m", "spinedesign", "optimize", "--joints", "SACR+L4", "--out"]
    first = subprocess.run(cmd + [str(tmp_path / "a")], capture_output=True, text=True, env=env, timeout=600)
    assert first.returncode == 0, first.stderr[-2000:]
    libraries = sorted((tmp_path / "cache").glob("*.so"))
    assert libraries
    for lib in libraries:
        with open(lib, "r+b") as f:  # in place, as a full disk leaves it
            f.truncate(lib.stat().st_size // 2)
    again = subprocess.run(cmd + [str(tmp_path / "b")], capture_output=True, text=True, env=env, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    assert "Traceback" not in again.stderr
    damaged = [ln for ln in again.stderr.splitlines() if "kernel cache:" in ln]
    assert len(damaged) == len(libraries) and all(ln.startswith("warning: ") and ln.endswith("; rebuilt")
                                                  for ln in damaged), again.stderr
    assert _untimed(tmp_path / "a" / "design.json") == _untimed(tmp_path / "b" / "design.json")
    assert all(damage(lib) is None for lib in libraries)
