"""Where the tests find the repository and the shared recordings."""

from __future__ import annotations

from pathlib import Path

#: This repository's root.
REPO = Path(__file__).resolve().parents[1]
#: The package's source.
SRC = REPO / "src" / "spinedesign"
#: The public recordings beside the repository (tests skip cleanly when it is absent).
SHARED = REPO.parent / "shared" / "data"
