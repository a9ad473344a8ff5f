"""The bundled example study: synthetic, made by the model vertebral column.

``python -m spinedesign.synthetic.bundle DIR`` writes the two subjects' four
seated motions (bow, back stretch, arm raise, typing; 9 back markers, 120 Hz)
as OpenSim TRC files plus the problem file ``default.toml``. The package ships
the output in ``spinedesign/data/default``; a test checks that it is exactly
what this module writes, so the example stays reproducible.
"""

from __future__ import annotations

import sys
from pathlib import Path

from spinedesign.recordings.readers import write_trc
from spinedesign.synthetic.vertebral import MARKERS, default_study

SEED = 0

_TOML = """\
# The bundled example study. SYNTHETIC: made by spinedesign.synthetic.vertebral
# (a planar model vertebral column with textbook segment sizes and ranges of
# motion, skin markers on the spinous processes, 0.5 mm noise), seed {seed}.
# Regenerate with: python -m spinedesign.synthetic.bundle <folder>
name = "default"
markers = [{markers}]

[plane]
up = "auto"        # the TRC files do not state it; detected as +z
forward = "auto"   # detected: the largest excursion of C7 is the bow
base = "fixed"

[reference]
kind = "rest"      # the first 0.5 s of every trial
rest_seconds = 0.5

[constraints]
max_joints = 4
min_link_mm = 100
joint_range_deg = [-3, 17]

{trials}"""


def write_bundle(folder: str | Path, seed: int = SEED) -> list[Path]:
    """Write the example study into ``folder``; returns the files written."""
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    written, blocks = [], []
    for subject, motion, trial in default_study(seed=seed):
        name = f"{subject}_{motion}.trc"
        write_trc(out / name, trial, units="mm")
        written.append(out / name)
        blocks.append(f'[[trials]]\nfile = "{name}"\nsubject = "{subject}"\nmotion = "{motion}"\n')
    toml = _TOML.format(seed=seed, markers=", ".join(f'"{m}"' for m in MARKERS), trials="\n".join(blocks))
    (out / "default.toml").write_text(toml)
    written.append(out / "default.toml")
    return written


if __name__ == "__main__":  # pragma: no cover
    for p in write_bundle(sys.argv[1] if len(sys.argv) > 1 else "."):
        print(p)
