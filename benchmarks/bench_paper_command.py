"""Paper mode end to end: the 255-structure, 12,000-frame search against the
whole ``spinedesign optimize`` command a user runs on the same data as files.

    python benchmarks/bench_paper_command.py [--frames 12000] [--repeat 3]

In one run, on the planted 9-marker chain of ``bench_search.py`` (joints at
sites 0, 3, 6; 1 mm noise; -3..17 deg):

1. the search in-process (``search_structures``, verification and
   certificates included, as the command runs it), best of ``--repeat``
   after a warm-up;
2. the same search without verification (the figure quoted before the
   certificates existed);
3. the whole command in a fresh process, from TRC files on the command line:
   ``spinedesign optimize planted_*.trc --markers M0,...,M8 --mode paper
   --max-joints 8 --min-link 0 --allow-shortfall``, best of ``--repeat``
   (start-up, reading, search, sizing, plots, exports, commit).

Prints the ratio of the command to the search and writes
``benchmarks/out/paper_command.json``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from spinedesign.kinematics.chain import Structure
from spinedesign.modes.paper.search import SearchOptions, search_structures
from spinedesign.recordings.readers import write_trc
from spinedesign.study.fitdata import FitData, Group
from spinedesign.study.settings import Constraints
from spinedesign.synthetic.planted import planted_chain

from _timing import best_of  # noqa: E402 - benchmarks/ is on sys.path when a script runs

OUT = Path(__file__).resolve().parent / "out"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=12000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    pl = planted_chain(9, (0, 3, 6), n_frames=args.frames, noise_m=0.001, range_deg=(-3.0, 17.0), seed=0)
    data = FitData(pl.xy, pl.trial_of_frame, pl.motions)
    group = Group("planted", data, pl.chain.shape)
    options = SearchOptions(Constraints(max_joints=8, min_link_m=0.0))
    search_structures([Group("warm", data.subset(np.arange(300)), pl.chain.shape)], pl.names, options)
    t_search, res = best_of(lambda: search_structures([group], pl.names, options), args.repeat)
    t_plain, _ = best_of(lambda: search_structures([group], pl.names, replace(options, verify_best=False)),
                         args.repeat)
    chosen = res.best[3]
    print(f"search, 255 structures x {args.frames} frames, verified and certified: {t_search:.2f} s "
          f"(best 3 joints {chosen.label}, planted found: {chosen.structure == Structure.at_sites((0, 3, 6), 9)}, "
          f"angles certified in {chosen.certificate.certified} of {chosen.certificate.frames} frames)")
    print(f"search without verification: {t_plain:.2f} s")
    with tempfile.TemporaryDirectory() as tmp:
        files = []
        for motion, trial in zip(pl.motions, pl.trials()):
            path = Path(tmp) / f"planted_{motion}.trc"
            write_trc(path, trial)
            files.append(str(path))
        cmd = [sys.executable, "-m", "spinedesign", "optimize", *files, "--markers", ",".join(pl.names),
               "--mode", "paper", "--max-joints", "8", "--min-link", "0", "--allow-shortfall",
               "--out", str(Path(tmp) / "out"), "--force"]
        subprocess.run(cmd, check=True, capture_output=True)  # warm the on-disk caches

        def command():
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                raise SystemExit(f"command failed: {proc.stderr.strip()[-300:]}")
            return proc.stdout

        t_cmd, stdout = best_of(command, args.repeat)
    print(f"whole command from files (start-up to the last file written): {t_cmd:.2f} s "
          f"= {t_cmd / t_search:.2f}x the search")
    OUT.mkdir(exist_ok=True)
    (OUT / "paper_command.json").write_text(json.dumps({
        "frames": args.frames, "structures": len(res.scores), "search_s": t_search, "search_unverified_s": t_plain,
        "command_s": t_cmd, "command_over_search": t_cmd / t_search,
        "found_planted": chosen.structure == Structure.at_sites((0, 3, 6), 9),
        "certified_frames": chosen.certificate.certified, "frames_total": chosen.certificate.frames,
        "summary": stdout.strip().splitlines()[:2]}, indent=2) + "\n")
    print(f"wrote {OUT / 'paper_command.json'}")


if __name__ == "__main__":
    main()
