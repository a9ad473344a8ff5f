"""What the survey's self-judging cases share: the real command in a
subprocess, and the verdict on a refusal."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def spinedesign(*argv: object, env: dict | None = None, timeout: float = 300, cwd: Path | None = None,
                stdin: object = subprocess.DEVNULL, **popen) -> tuple[int, str, str]:
    """Exit code, stdout and stderr of ``spinedesign ARGV`` run as a user would."""
    done = subprocess.run([sys.executable, "-m", "spinedesign", *[str(a) for a in argv]], capture_output=True,
                          text=True, errors="backslashreplace", timeout=timeout, cwd=cwd, stdin=stdin,
                          env={**os.environ, **(env or {})}, **popen)
    return done.returncode, done.stdout, done.stderr


def refused(code: int, err: str, *needles: str) -> tuple[bool, str]:
    """A clean refusal: exit 2, exactly one ``spinedesign: error:`` line (warnings aside),
    no traceback, and the line says each of ``needles``."""
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("warning:")]
    ok = code == 2 and len(lines) == 1 and lines[0].startswith("spinedesign: error:") and "Traceback" not in err \
        and all(n in lines[0] for n in needles)
    return ok, lines[-1] if lines else f"exit {code}, nothing said"


def tree(folder: Path) -> dict[str, bytes]:
    """Every file below ``folder`` and its bytes (symlinks as their targets)."""
    found = {}
    for path in sorted(folder.rglob("*")):
        if path.is_symlink():
            found[path.relative_to(folder).as_posix()] = os.readlink(path).encode()
        elif path.is_file():
            found[path.relative_to(folder).as_posix()] = path.read_bytes()
    return found
