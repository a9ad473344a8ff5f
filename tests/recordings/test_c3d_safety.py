"""A corrupt recording cannot take the process down (issue 21): C3D files are
read by ezc3d in a child process with memory and time limits, and every
reader checks sizes before it allocates."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from spinedesign.errors import DataError
from spinedesign.files import isolated
from spinedesign.files.isolated import IsolationFailure, run_isolated
from spinedesign.recordings import readers
from spinedesign.recordings.readers import read_trial

from tests._paths import REPO, SHARED

SAMPLES = SHARED / "third-party-samples"
VICON = SAMPLES / "btk_shd01.c3d"
#: One byte of btk_shd01.c3d's parameter section that made ezc3d 1.5 segfault
#: (found by benchmarks/c3d_fuzz.py against the unguarded reader).
SEGFAULT_BYTE = (3061, 223)

posix_only = pytest.mark.skipif(not isolated.can_isolate(), reason="needs os.fork")


def _cli(*args: object, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"))
    return subprocess.run([sys.executable, "-m", "spinedesign", *map(str, args)], capture_output=True, text=True,
                          timeout=120, cwd=cwd, env=env)


def _one_error_line(proc: subprocess.CompletedProcess, path: Path) -> str:
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip() and "warning:" not in line]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("spinedesign: error:") and path.name in lines[0]
    return lines[0]


def _small_c3d(folder: Path, n_frames: int = 50) -> Path:
    """A small valid C3D written by ezc3d (4 markers)."""
    ezc3d = pytest.importorskip("ezc3d")
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = ["A", "B", "C", "D"]
    points = np.ones((4, 4, n_frames))
    points[:3] = 100.0 * (1 + np.arange(4))[None, :, None] + np.linspace(0, 10, n_frames)[None, None, :]
    c3d["data"]["points"] = points
    path = folder / "small.c3d"
    c3d.write(str(path))
    return path


# -- the child-process runner -------------------------------------------------------------------


def _segfault() -> None:
    os.kill(os.getpid(), signal.SIGSEGV)


@posix_only
def test_runner_returns_result_and_reraises():
    arrays = run_isolated(lambda: (np.arange(6.0), {"a": ["x"]}), memory_bytes=2 ** 28, timeout_s=30)
    assert np.array_equal(arrays[0], np.arange(6.0)) and arrays[1] == {"a": ["x"]}
    with pytest.raises(DataError, match="inner"):
        run_isolated(lambda: (_ for _ in ()).throw(DataError("inner")), memory_bytes=None, timeout_s=30)


@posix_only
def test_runner_turns_a_crash_a_memory_hog_and_a_hang_into_failures():
    with pytest.raises(IsolationFailure) as crash:
        run_isolated(_segfault, memory_bytes=None, timeout_s=30)
    assert crash.value.reason == "signal" and crash.value.signal_number == signal.SIGSEGV
    with pytest.raises(IsolationFailure) as hog:
        run_isolated(lambda: bytearray(2 ** 31), memory_bytes=2 ** 27, timeout_s=30)
    assert hog.value.reason == "memory"
    start = time.monotonic()
    with pytest.raises(IsolationFailure) as hang:
        run_isolated(time.sleep, 60, memory_bytes=None, timeout_s=0.5)
    assert hang.value.reason == "timeout" and time.monotonic() - start < 10


@posix_only
def test_a_crashing_reader_is_one_line_naming_the_file(tmp_path, monkeypatch):
    path = _small_c3d(tmp_path)
    monkeypatch.setattr(readers, "_c3d_ezc3d_child", lambda *args: _segfault())
    with pytest.raises(DataError, match=r"small\.c3d: the C3D reader crashed on this file \(signal 11, SIGSEGV\)"):
        read_trial(path)


@posix_only
def test_a_reader_out_of_memory_or_time_is_one_line(tmp_path, monkeypatch):
    path = _small_c3d(tmp_path)
    monkeypatch.setattr(readers, "_c3d_ezc3d_child", lambda *args: bytearray(2 ** 31))
    monkeypatch.setattr(readers, "_c3d_memory_budget", lambda size: 2 ** 27)
    with pytest.raises(DataError, match=r"small\.c3d: the C3D reader needed more than 128 MiB of memory"):
        read_trial(path)
    monkeypatch.setattr(readers, "_c3d_ezc3d_child", lambda *args: time.sleep(60))
    monkeypatch.setattr(readers, "_C3D_TIMEOUT_BASE_S", 0.5)
    with pytest.raises(DataError, match=r"small\.c3d: the C3D reader did not finish within 1 s"):
        read_trial(path)


def test_a_valid_c3d_reads_the_same_through_the_child(tmp_path):
    path = _small_c3d(tmp_path)
    trial = read_trial(path)
    assert trial.positions.shape == (50, 4, 3)
    assert np.allclose(trial.positions[0, :, 0], [0.1, 0.2, 0.3, 0.4])


# -- pre-checks before ezc3d --------------------------------------------------------------------


def test_more_frames_than_the_file_holds_is_refused_before_ezc3d(tmp_path, monkeypatch):
    path = _small_c3d(tmp_path, n_frames=200)
    data = path.read_bytes()
    path.write_bytes(data[:len(data) - 100 * 4 * 4 * 4])  # drop the last 100 frames' bytes
    monkeypatch.setattr(readers, "_c3d_ezc3d", lambda *a, **k: pytest.fail("ezc3d was called"))
    with pytest.raises(DataError, match=r"file is truncated \(it states 200 frames but has room for only 1\d\d\)"):
        read_trial(path)


# -- mutants of a real Vicon file ---------------------------------------------------------------


@pytest.mark.skipif(not VICON.is_file(), reason=f"{VICON} is absent")
@posix_only
def test_segfaulting_parameter_mutant_is_one_line_exit_2(tmp_path):
    data = bytearray(VICON.read_bytes())
    at, value = SEGFAULT_BYTE
    data[at] = value
    path = tmp_path / "mutant.c3d"
    path.write_bytes(bytes(data))
    line = _one_error_line(_cli("inspect", path, cwd=tmp_path), path)
    assert "the file is corrupt" in line or "malformed" in line


@pytest.mark.skipif(not VICON.is_file(), reason=f"{VICON} is absent")
def test_mutant_stating_huge_frames_is_refused_quickly_before_ezc3d(tmp_path, monkeypatch):
    """POINT:FRAMES raised to 60000 in a 127 KiB file: ezc3d would read and allocate past its end."""
    data = bytearray(VICON.read_bytes())
    name = data.index(b"FRAMES", 512)  # the record: name, offset (2), type (1), dimensions (1, 0 here), value
    assert data[name + 8:name + 10] == b"\x02\x00"  # a 16-bit integer scalar
    data[name + 10:name + 12] = (60000).to_bytes(2, "little")
    path = tmp_path / "hog.c3d"
    path.write_bytes(bytes(data))
    monkeypatch.setattr(readers, "_c3d_ezc3d", lambda *a, **k: pytest.fail("ezc3d was called"))
    start = time.monotonic()
    with pytest.raises(DataError, match=r"hog\.c3d: file is truncated \(it states 60000 frames"):
        read_trial(path)
    assert time.monotonic() - start < 10


# -- text formats -------------------------------------------------------------------------------


def _trc_header(path: Path) -> Path:
    path.write_text("PathFileType\t4\t(X/Y/Z)\tx.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n"
                    "100\t100\t10\t1\tmm\nFrame#\tTime\tA\n\t\tX1\tY1\tZ1\n")
    return path


def test_sparse_2gib_trc_is_one_line_at_once(tmp_path):
    path = _trc_header(tmp_path / "sparse.trc")
    os.truncate(path, 2 * 1024 ** 3)  # a sparse file: no disk used
    start = time.monotonic()
    with pytest.raises(DataError, match=r"sparse\.trc: is a binary file, not text"):
        read_trial(path)
    assert time.monotonic() - start < 5
    _one_error_line(_cli("inspect", path, cwd=tmp_path), path)


def test_text_larger_than_max_samples_need_is_refused_before_reading(tmp_path):
    path = _trc_header(tmp_path / "huge.trc")
    with path.open("a") as handle:
        handle.write(" " * 8192)
    os.truncate(path, readers.MAX_TEXT_BYTES + 1)  # text start, sparse beyond it
    start = time.monotonic()
    with pytest.raises(DataError, match=r"huge\.trc: is 1\.25 GiB, more than the 1\.25 GiB a text recording may be"):
        read_trial(path)
    assert time.monotonic() - start < 5


def test_memory_error_while_reading_is_one_line(tmp_path, monkeypatch):
    path = _trc_header(tmp_path / "x.trc")

    def no_memory(*args, **kwargs):
        raise MemoryError

    monkeypatch.setattr(readers, "_trc_header", no_memory)
    with pytest.raises(DataError, match=r"x\.trc: there is not enough memory to read this file"):
        read_trial(path)
