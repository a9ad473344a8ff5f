"""Hostile recordings for hostile_survey.py (issue 21): C3D files that crashed,
exhausted or out-counted the reader, and a 2 GiB sparse TRC.

``cases(tmp)`` returns ``(kind, "custom", check)`` tuples; ``check()`` builds
its input under ``tmp``, runs ``spinedesign inspect`` in a subprocess and
returns ``(ok, said)``: ok when the command exits 2 with exactly one stderr
line starting ``spinedesign: error:`` (``warning:`` lines allowed), no
traceback, and nothing written outside ``tmp``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Callable

SAMPLES = Path(__file__).resolve().parents[2] / "shared" / "data" / "third-party-samples"
VICON = SAMPLES / "btk_shd01.c3d"
#: A parameter-section byte of btk_shd01.c3d that segfaulted ezc3d (benchmarks/c3d_fuzz.py).
SEGFAULT_BYTE = (3061, 223)


def _small_c3d(path: Path, n_frames: int = 200) -> Path:
    """A small valid C3D written by ezc3d (4 markers)."""
    import ezc3d
    import numpy as np

    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = ["A", "B", "C", "D"]
    points = np.ones((4, 4, n_frames))
    points[:3] = 100.0 * (1 + np.arange(4))[None, :, None]
    c3d["data"]["points"] = points
    c3d.write(str(path))
    return path


def _base_c3d(tmp: Path) -> bytearray:
    """The Vicon sample's bytes, or a small ezc3d file's when ../shared/data is absent."""
    if VICON.is_file():
        return bytearray(VICON.read_bytes())
    return bytearray(_small_c3d(tmp / "base.c3d").read_bytes())


def _outside(tmp: Path) -> set[Path]:
    """Files under the folder holding ``tmp`` but not under ``tmp`` (the command runs in ``tmp``)."""
    return set(tmp.parent.rglob("*")) - set(tmp.rglob("*")) - {tmp}


def _run(tmp: Path, path: Path) -> tuple[bool, str]:
    """``spinedesign inspect path``: ok if it is one clean error line and nothing was written outside tmp."""
    before = _outside(tmp)
    proc = subprocess.run([sys.executable, "-m", "spinedesign", "inspect", str(path)], capture_output=True,
                          text=True, timeout=300, cwd=tmp)
    lines = [line for line in proc.stderr.splitlines() if line.strip() and "warning:" not in line]
    said = lines[-1] if lines else f"exit {proc.returncode}, no message"
    ok = (proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("spinedesign: error:")
          and "Traceback" not in proc.stderr and _outside(tmp) == before)
    return ok, said


def _segfault_mutant(tmp: Path) -> tuple[bool, str]:
    data = _base_c3d(tmp)
    if VICON.is_file():
        at, value = SEGFAULT_BYTE
        data[at] = value
    else:  # the small file's parameter section: the same kind of damage, a record's name length
        data[512 + 4] = 0x7F
    path = tmp / "segfault_mutant.c3d"
    path.write_bytes(bytes(data))
    return _run(tmp, path)


def _memory_hog_mutant(tmp: Path) -> tuple[bool, str]:
    """POINT:FRAMES raised to 60000: ezc3d would read and allocate frames far past the file's end."""
    data = _base_c3d(tmp)
    name = data.index(b"FRAMES", 512)
    data[name + 10:name + 12] = (60000).to_bytes(2, "little")
    path = tmp / "memory_hog_mutant.c3d"
    path.write_bytes(bytes(data))
    return _run(tmp, path)


def _sparse_trc(tmp: Path) -> tuple[bool, str]:
    path = tmp / "sparse.trc"
    path.write_text("PathFileType\t4\t(X/Y/Z)\tsparse.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n"
                    "100\t100\t10\t1\tmm\nFrame#\tTime\tA\n\t\tX1\tY1\tZ1\n")
    os.truncate(path, 2 * 1024 ** 3)  # sparse: no disk used
    try:
        return _run(tmp, path)
    finally:
        path.unlink()


def _more_frames_than_held(tmp: Path) -> tuple[bool, str]:
    path = _small_c3d(tmp / "short_data.c3d", n_frames=400)
    data = path.read_bytes()
    path.write_bytes(data[:len(data) - 300 * 4 * 4 * 4])  # the frames stated, but 300 of them cut off
    return _run(tmp, path)


def cases(tmp: Path) -> list[tuple[str, str, Callable[[], tuple[bool, str]]]]:
    """The hostile C3D and TRC cases, each checked under ``tmp``."""
    tmp.mkdir(parents=True, exist_ok=True)
    return [
        ("c3d: parameter-section mutant that segfaulted ezc3d", "custom", lambda: _segfault_mutant(tmp)),
        ("c3d: mutant stating 60000 frames (memory hog)", "custom", lambda: _memory_hog_mutant(tmp)),
        ("trc: 2 GiB sparse file after a valid header", "custom", lambda: _sparse_trc(tmp)),
        ("c3d: data section states more frames than the file holds", "custom", lambda: _more_frames_than_held(tmp)),
    ]


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        for kind, _, check in cases(Path(folder) / "work"):
            ok, said = check()
            print(f"{'clean' if ok else 'DEFECT'}  {kind}: {said}")
