"""``python -m spinedesign`` and the ``spinedesign`` command: the signal
handlers go in before the command line's (heavy) imports."""

from __future__ import annotations

import sys

from spinedesign.interrupt import run


def _cli(argv: list[str] | None) -> int:
    from spinedesign.cli import main

    return main(argv)


def main(argv: list[str] | None = None) -> int:
    return run(_cli, argv)


if __name__ == "__main__":
    sys.exit(main())
