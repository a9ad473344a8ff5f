"""Running the command line inside a test."""

from __future__ import annotations

from spinedesign.cli import main


def run(argv: list, capsys) -> tuple[int, str, str]:
    """Exit code, stdout and stderr of ``spinedesign ARGV``."""
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(code: int, err: str) -> str:
    """The single error line of a clean failure (exit 2, no traceback)."""
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("warning:")]
    assert code == 2 and len(lines) == 1 and lines[0].startswith("spinedesign: error:"), err
    assert "Traceback" not in err
    return lines[0]
