"""Animations and the impression study of a saved design (paper Sec. III).

Both need the measured markers, so they read the recordings that the design's
problem names again, and refuse them if they changed since the design was
made (their SHA-256 is in design.json).

* :func:`write_animations` -- per trial, the Fig. 9 line animation (measured
  beside robot; GIF, and MP4 where ffmpeg exists) and a Fig. 12 stroboscope.
* :func:`prepare_study` -- blinded stimuli of the original motion and of the
  best model at each joint count, one per motion, in a randomised order that
  is recorded; the rating sheet and its key.
* :func:`analyse_ratings` -- filled sheets to box plots and statistics.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spinedesign.outputs import animations as animate
from spinedesign.impression import ratings
from spinedesign.files.transaction import OutputSet
from spinedesign.errors import DataError, ProblemError
from spinedesign.files.digest import file_sha256
from spinedesign.files.names import csv_frame, file_stem
from spinedesign.modes import of as mode_of
from spinedesign.modes.base import parse_joints
from spinedesign.study.problem import problem_from_dict
from spinedesign.study.study import Study, load_study
from spinedesign.robot.description import Robot, load_design


def load_measured(robot: Robot) -> Study:
    """The study behind a design, read again from its recordings, each
    checked against the design's record of it (hash and frame count)."""
    study = load_study(problem_from_dict(robot.record["problem"], where="design.json problem"))
    recorded = {d["trial"]: d for d in robot.record.get("data", [])}
    frames = {m.trial: len(m.q) for m in robot.motions}
    for t in study.trials:
        rec = recorded.get(t.name)
        if rec is None or t.name not in frames:
            raise DataError(f"{t.path}: trial {t.name!r} is not in the design; rerun spinedesign optimize")
        digest = file_sha256(t.path) or "unreadable"
        if rec.get("sha256") and digest != rec["sha256"]:
            raise DataError(f"{t.path}: changed since the design was made (sha256 {digest[:12]}, the design "
                            f"has {rec['sha256'][:12]}); rerun spinedesign optimize")
        if len(t.xy) != frames[t.name]:
            raise DataError(f"{t.path}: {len(t.xy)} frames, the design fitted {frames[t.name]}")
    return study


def _pick_trials(robot: Robot, names: list[str] | None) -> list[int]:
    known = [m.trial for m in robot.motions]
    if not names:
        return list(range(len(known)))
    out = []
    for n in names:
        if n not in known:
            raise ProblemError(f"animate.trial {n!r}: not a trial of the design (trials: {', '.join(known)})",
                               settings=("animate.trial",))
        out.append(known.index(n))
    return out


def animation_file(trial: str, suffix: str) -> str:
    """The file name of a trial's animation (``suffix`` ``.gif``, ``.mp4`` or
    ``_stroboscope.png``): its :func:`.names.file_stem`, never a path."""
    return f"{file_stem(trial)}{suffix}"


def animation_names(robot: Robot, trials: list[int], mp4: bool) -> list[str]:
    """The files :func:`write_animations` writes for ``trials`` (indices into the motions)."""
    suffixes = (".gif",) + ((".mp4",) if mp4 else ()) + ("_stroboscope.png",)
    return [animation_file(robot.motions[k].trial, suffix) for k in trials for suffix in suffixes]


def write_animations(design_path: Path, out: Path | None = None, trials: list[str] | None = None,
                     fps: float = 30.0, force: bool = False, mp4: bool | None = None) -> list[Path]:
    """Fig. 9 animations and Fig. 12 stroboscopes of a design's trials
    (default: every trial) into ``out`` (default ``animations/`` beside the
    design). MP4 is written when ffmpeg exists, unless ``mp4`` says otherwise."""
    robot = load_design(design_path)
    out = Path(out) if out is not None else Path(design_path).parent / "animations"
    chosen = _pick_trials(robot, trials)
    if mp4 is None:
        mp4 = animate.ffmpeg_available()
    elif mp4 and not animate.ffmpeg_available():
        raise ProblemError("animate.mp4: ffmpeg is not installed", settings=("animate.mp4",))
    names = animation_names(robot, chosen, mp4)
    with OutputSet(out, names, force) as outputs:
        study = load_measured(robot)
        by_name = {t.name: t for t in study.trials}
        for k in chosen:
            m = robot.motions[k]
            measured = by_name[m.trial].xy - robot.origin
            markers, joints = robot.marker_positions(m.q), robot.joint_positions(m.q)
            links = np.concatenate([np.zeros((len(m.q), 1, 2)), joints, markers[:, -1:]], axis=1)
            title = f"{m.trial}: {robot.n_joints} joints, {'+'.join(robot.joint_names)}"
            for suffix in (".gif",) + ((".mp4",) if mp4 else ()):
                animate.write_comparison(outputs.scratch / animation_file(m.trial, suffix), measured, markers,
                                         joints, m.rate_hz, fps=fps, title=title, links=links)
            animate.write_stroboscope(outputs.scratch / animation_file(m.trial, "_stroboscope.png"), markers,
                                      joints, m.rate_hz, measured=measured, title=title, links=links)
        return outputs.commit()


# --------------------------------------------------------------------------- #
# The impression study
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class ModelMotion:
    """One stimulus source: a model's virtual markers per trial (T, M, 2), m,
    in the study's sagittal frame."""

    model: str
    structure: str
    rms_mm: float
    xy: dict[str, np.ndarray]


def model_motions(robot: Robot, study: Study) -> list[ModelMotion]:
    """The best model at each joint count, refitted from its recorded
    geometry, and the original motion."""
    out = [ModelMotion("original", "measured", 0.0, {t.name: t.xy for t in study.trials})]
    mode = mode_of(robot.mode)
    best = robot.record.get("best", {})
    for n in sorted(best, key=int):
        entry = best[n]
        structure = parse_joints(entry["joints"], study.marker_names)
        centres = np.asarray(entry["centres_mm"]) / 1000 if "centres_mm" in entry else None
        out.append(ModelMotion(str(n), entry["joints"], float(entry["rms_mm"]), mode.replay(study, structure, centres)))
    return out


def _stimulus_trials(study: Study, trials: list[str] | None) -> list[str]:
    """One trial per motion (the first of each), or the trials asked for."""
    names = [t.name for t in study.trials]
    if trials:
        for n in trials:
            if n not in names:
                raise ProblemError(f"study.trial {n!r}: not a trial of the design (trials: {', '.join(names)})",
                                   settings=("study.trial",))
        return list(trials)
    seen: dict[str, str] = {}
    for t in study.trials:
        seen.setdefault(t.motion or t.name, t.name)
    return list(seen.values())


#: The most raters a rating sheet is made for (a block of rows each).
MAX_RATERS = 1000
STUDY_FILES = ("stimuli", "rating_sheet.csv", "key.csv", "instructions.txt", "models.csv", "plan.json")


def prepare_study(design_path: Path, out: Path | None = None, seed: int = 0, raters: int = 5,
                  trials: list[str] | None = None, fps: float = 30.0, force: bool = False) -> list[Path]:
    """Write an impression study into ``out`` (default ``study/`` beside the
    design): stimuli/Sxx.gif, the blank rating sheet, the unblinding key,
    instructions, the models shown and the plan (seed, order)."""
    robot = load_design(design_path)
    out = Path(out) if out is not None else Path(design_path).parent / "study"
    if not 1 <= raters <= MAX_RATERS:
        raise ProblemError(f"study.raters {raters}: expected 1 to {MAX_RATERS} raters", settings=("study.raters",))
    if seed < 0:  # numpy's generators take seeds from 0 up, of any size
        raise ProblemError(f"study.seed {seed}: expected a whole number from 0 up", settings=("study.seed",))
    with OutputSet(out, STUDY_FILES, force, replace_set=True) as outputs:
        study = load_measured(robot)
        chosen = _stimulus_trials(study, trials)
        for name in chosen:  # a rating sheet's cells are read back stripped
            if name != name.strip() or not name.isprintable():
                raise ProblemError(f"trial {name!r}: a stimulus trial's name cannot have leading or trailing "
                                   "spaces or control characters (the rating sheets are CSV); rename the trial")
        models = model_motions(robot, study)
        plan = ratings.stimulus_plan([m.model for m in models], chosen, seed)
        scratch = outputs.scratch
        (scratch / "stimuli").mkdir()
        by_model = {m.model: m for m in models}
        rate = {t.name: float(t.trial.rate_hz) for t in study.trials}
        limits = {trial: animate.shared_limits(*[m.xy[trial] for m in models]) for trial in chosen}
        for row in plan.itertuples():
            animate.write_stimulus(scratch / row.file, by_model[row.model].xy[row.motion], rate[row.motion],
                                   fps=fps, limits=limits[row.motion])
        ratings.write_rating_sheet(scratch / "rating_sheet.csv", plan, raters)
        ratings.write_key(scratch / "key.csv", plan)
        (scratch / "instructions.txt").write_text(ratings.sheet_instructions() + "\n")
        import pandas as pd
        shown = pd.DataFrame([{"model": m.model, "structure": m.structure, "rms_mm": m.rms_mm} for m in models])
        csv_frame(shown).to_csv(scratch / "models.csv", index=False)
        (scratch / "plan.json").write_text(json.dumps({
            "seed": seed, "raters": raters, "fps": fps, "trials": chosen, "models": [m.model for m in models],
            "design": str(Path(design_path).resolve()), "n_stimuli": len(plan),
            "note": "key.csv unblinds the stimuli: keep it from the raters"}, indent=2) + "\n")
        return outputs.commit()


def models_order(key_models: list[str]) -> list[str]:
    """'original' first, then joint counts in increasing order, then the rest."""
    numbers = sorted((m for m in key_models if m.isdigit()), key=int)
    rest = [m for m in key_models if m != "original" and not m.isdigit()]
    return (["original"] if "original" in key_models else []) + numbers + rest


def analyse_ratings(sheets: list[Path], key: Path, out: Path, force: bool = False,
                    allow_missing: bool = False) -> tuple[ratings.RatingsAnalysis, list[Path]]:
    """Read filled rating sheets, test the models' differences and write the report."""
    table = ratings.read_ratings(list(sheets), key, allow_missing=allow_missing)
    order = models_order(list(dict.fromkeys(table.attrs.get("models") or table["model"].tolist())))
    analysis = ratings.analyse(table, models_order=order)
    return analysis, ratings.write_analysis(out, analysis, table, force=force)
