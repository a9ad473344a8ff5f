"""The front door: the library functions that the command line calls, one
per command (``optimize``, ``export``, ``sweep``, ``inspect``, and the
impression study's ``animate``, ``study`` and ``ratings``)."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Callable

from spinedesign import pipeline
from spinedesign.dimension.spine import SpineDesign
from spinedesign.errors import ProblemError
from spinedesign.files.names import file_stem
from spinedesign.files.transaction import OutputSet
from spinedesign.impression.workflow import analyse_ratings, prepare_study, write_animations
from spinedesign.modes import for_problem
from spinedesign.modes.base import ModeResult
from spinedesign.outputs.exports import EXPORT_KINDS, export_names
from spinedesign.outputs.report import OUTPUT_FILES, render_outputs
from spinedesign.recordings.readers import check_units, read_trial, summarize
from spinedesign.robot.description import Robot
from spinedesign.robot.designs import load_robot
from spinedesign.robot.sizing import Sizing, load_catalog
from spinedesign.study.glitches import drop_glitches
from spinedesign.study.markers import parse_markers, spine_length, spine_positions
from spinedesign.study.plane import PlaneOptions, Recording, axis_label, planarity
from spinedesign.study.problem import ProblemSpec, ReferenceSpec, parse_joint_range, problem_from_dict, read_problem
from spinedesign.study.study import Study, load_study, orient_recordings, resolve_base, rest_frames
from spinedesign.sweep.run import AXIS_OPTIONS, Axis, SweepOptions, axes_from_table, parse_axis, plan_cases, run_sweep

log = logging.getLogger(__name__)

__all__ = ["Overrides", "SweepOptions", "analyse_ratings", "build_problem", "default_problem_path", "export",
           "inspect", "optimize", "orientation_lines", "prepare_study", "sweep", "write_animations"]


def default_problem_path() -> Path:
    """The bundled synthetic example study (see :mod:`spinedesign.synthetic.bundle`)."""
    return Path(str(resources.files("spinedesign") / "data" / "default" / "default.toml"))


@dataclass(frozen=True)
class Overrides:
    """Problem settings given on the command line; None keeps the file's value.
    Lengths in mm and angles in degrees, as typed."""

    markers: str | None = None
    max_joints: int | None = None
    min_link_mm: float | None = None
    joint_range: str | None = None  # LO,HI
    reference: str | None = None
    rest_seconds: float | None = None
    up: str | None = None
    forward: str | None = None
    base: str | None = None
    plane_per: str | None = None
    units: str | None = None
    subject_per_file: bool | None = None
    tolerance_pct: float | None = None
    mode: str | None = None
    max_depth_mm: float | None = None
    max_speed_deg_s: float | None = None
    smooth: float | None = None
    objective: str | None = None
    joints: str | None = None
    verify: bool | None = None
    time_limit_s: float | None = None
    per_subject: bool | None = None
    catalog: str | None = None
    axes: str | None = None  # flexion,lateral,twist
    lateral_range: str | None = None  # LO,HI
    twist_range: str | None = None  # LO,HI
    attach: str | None = None  # "LPSI,RPSI:base; LSHO,RSHO:top"


def build_problem(inputs: list[Path], overrides: Overrides) -> ProblemSpec:
    """A problem from a problem file, from recording files, or the bundled
    default when ``inputs`` is empty; command-line settings on top."""
    if len(inputs) == 1 and inputs[0].suffix.lower() == ".toml":
        spec = read_problem(inputs[0])
        raw = spec.model_dump()
    elif any(p.suffix.lower() == ".toml" for p in inputs):
        raise ProblemError("give either one problem file (.toml) or recording files, not both")
    elif inputs:
        if overrides.markers is None:
            raise ProblemError("problem.markers is required with recording files (bottom to top, e.g. "
                               "'SACR,T10,C7')", settings=("problem.markers",))
        # Recording files are one person (subject S1); plane.per = "auto" gives
        # each trial its own plane only where the placements in the lab differ.
        per_file = bool(overrides.subject_per_file)
        raw = {"name": inputs[0].stem if len(inputs) == 1 else "study", "markers": overrides.markers,
               "trials": [{"file": str(p), **({"subject": p.stem} if per_file else {})} for p in inputs],
               "base_dir": str(Path.cwd())}
    else:
        spec = read_problem(default_problem_path())
        raw = spec.model_dump()
    if overrides.subject_per_file and not (inputs and inputs[0].suffix.lower() != ".toml"):
        raise ProblemError("inputs.subject_per_file applies to recording files given on the command line; "
                           "a problem file names each trial's subject", settings=("inputs.subject_per_file",))
    raw, flags = _apply(raw, overrides)
    return problem_from_dict(raw, where="options", flags=flags)


def _apply(raw: dict, o: Overrides) -> tuple[dict, dict[str, str]]:
    """The problem with the command-line settings on top, and which keys they
    set (dotted key -> the option as typed, for messages)."""
    def typed(flag: str, value) -> str:
        if isinstance(value, tuple):
            value = ",".join(f"{v:g}" for v in value)
        return f"{flag} {value:g}" if isinstance(value, float) else f"{flag} {value!r}"

    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in raw.items()}
    flags: dict[str, str] = {}
    for key in ("plane", "reference", "constraints", "search"):
        raw.setdefault(key, {})
    if o.markers is not None:
        raw["markers"] = o.markers
        flags["markers"] = typed("--markers", o.markers)
    if o.joint_range is not None:
        raw["constraints"]["joint_range_deg"] = parse_joint_range(o.joint_range)
        flags["constraints.joint_range_deg"] = typed("--joint-range", raw["constraints"]["joint_range_deg"])
    for key, flag, value in (("lateral_range_deg", "--lateral-range", o.lateral_range),
                             ("twist_range_deg", "--twist-range", o.twist_range)):
        if value is not None:
            raw["constraints"][key] = parse_joint_range(value, option=f"constraints.{key}")
            flags[f"constraints.{key}"] = typed(flag, raw["constraints"][key])
    if o.axes is not None:
        raw["search"]["axes"] = [a.strip() for a in o.axes.split(",") if a.strip()]
        flags["search.axes"] = typed("--axes", o.axes)
    if o.attach is not None:
        raw["attach"] = parse_attach(o.attach)
        flags["attach"] = typed("--attach", o.attach)
    if o.reference is not None:
        kind, _, file = o.reference.partition(":")
        if kind not in ("mean", "rest", "static") or (kind == "static") != bool(file):
            raise ProblemError(f"reference.kind {o.reference!r}: expected mean, rest or static:FILE",
                               settings=("reference.kind",))
        raw["reference"]["kind"] = kind
        flags["reference.kind"] = flags["reference.static_file"] = typed("--reference", o.reference)
        if file:
            raw["reference"]["static_file"] = str(Path(file).resolve())
    choices = (("plane", "base", "--base", o.base, ("auto", "fixed", "follow")),
               ("plane", "per", "--plane-per", o.plane_per, ("auto", "subject", "trial", "study")),
               ("search", "mode", "--mode", o.mode, ("design", "paper")),
               ("search", "objective", "--objective", o.objective, ("sum", "worst-trial")))
    for section, key, flag, value, allowed in choices:
        if value is not None:
            if value not in allowed:
                raise ProblemError(f"{section}.{key} {value!r}: expected {', '.join(allowed[:-1])} or {allowed[-1]}",
                                   settings=(f"{section}.{key}",))
            raw[section][key] = value.replace("-", "_")
            flags[f"{section}.{key}"] = typed(flag, value)
    copies = (("constraints", "max_joints", "--max-joints", o.max_joints),
              ("constraints", "min_link_mm", "--min-link", o.min_link_mm),
              ("constraints", "max_depth_mm", "--max-depth", o.max_depth_mm),
              ("constraints", "max_speed_deg_s", "--max-speed", o.max_speed_deg_s),
              ("reference", "rest_seconds", "--rest-seconds", o.rest_seconds), ("plane", "up", "--up", o.up),
              ("plane", "forward", "--forward", o.forward), ("search", "tolerance_pct", "--tolerance", o.tolerance_pct),
              ("search", "smooth", "--smooth", o.smooth), ("search", "joints", "--joints", o.joints),
              ("search", "verify", "--verify", o.verify), ("search", "per_subject", "--per-subject", o.per_subject),
              ("search", "time_limit_s", "--time-limit", o.time_limit_s))
    for section, key, flag, value in copies:
        if value is not None:
            raw[section][key] = value
            flags[f"{section}.{key}"] = typed(flag, value)
    if o.units is not None:
        raw["trials"] = [dict(t, units=o.units) for t in raw["trials"]]
        flags["trials.*.units"] = typed("--units", o.units)
    if o.catalog is not None:
        raw.setdefault("hardware", {})
        raw["hardware"] = dict(raw["hardware"] or {}, catalog=str(Path(o.catalog).resolve()))
        flags["hardware.catalog"] = typed("--catalog", o.catalog)
    return raw, flags


def parse_attach(text: str) -> dict[str, list[str]]:
    """``--attach "LPSI,RPSI:base; LSHO,RSHO:top"`` as the problem's attach
    table: link ("base", "top" or a spine marker) -> marker names."""
    table: dict[str, list[str]] = {}
    for part in (p.strip() for p in text.split(";")):
        if not part:
            continue
        names, sep, link = part.rpartition(":")
        markers = [n.strip() for n in names.split(",") if n.strip()]
        if not sep or not link.strip() or not markers:
            raise ProblemError(f"problem.attach {part!r}: expected MARKER,MARKER:LINK (LINK base, top or a spine "
                               "marker), several separated by ;", settings=("problem.attach",))
        table.setdefault(link.strip(), []).extend(markers)
    return table


def orientation_lines(study: Study) -> list[str]:
    """How the study was oriented, one line per plane and one for the base."""
    lines = []
    frames = list(study.frames.items())
    if len(frames) > 3:  # one line per kind of decision, not a screenful of planes
        kinds: dict[str, int] = {}
        for _, f in frames:
            text = f"forward decided by {f.forward_source} ({f.orientation.get('agreement', 'given')}), up {f.up_source}"
            kinds[text] = kinds.get(text, 0) + 1
        lines += [f"{n} of {len(frames)} planes: {text}" for text, n in kinds.items()]
    else:
        for key, f in frames:
            o = f.orientation
            lines.append(f"plane {key}: forward {axis_label(f.forward)} (decided by {f.forward_source}; "
                         f"{o.get('agreement', 'given')}), up {axis_label(f.up)} ({f.up_source})")
    b = study.base
    lines.append(f"base: {b.kind} ({'auto: ' if b.source == 'auto' else 'given; '}the bottom marker travels "
                 f"{b.travel_m * 1000:.0f} mm from rest, follows above {b.to_dict()['threshold_mm']:.0f} mm)")
    return lines


@dataclass(frozen=True)
class OptimizeOutcome:
    study: Study
    result: ModeResult
    design: SpineDesign
    out: Path
    written: tuple[Path, ...]
    sizing: Sizing | None = None
    settled: dict[str, int] = field(default_factory=dict)  # structures per way of settling them ({}: all fitted)
    optimality: str = ""  # what is proven about the design (one line)
    timings_s: dict[str, float] = field(default_factory=dict)  # wall seconds per stage, in pipeline order


def optimize(spec: ProblemSpec, out: Path | None = None, force: bool = False,
             progress: Callable[[int, int], None] | None = None,
             allow_shortfall: bool = False) -> OptimizeOutcome:
    """Load the study, search the structures (or fit the one given), dimension
    the design, check it against its constraints, size its actuators and
    write every output, the manufacturing ones included (default
    ``results/<study>/``)."""
    out = Path(out) if out is not None else Path("results") / file_stem(spec.name)
    catalog = pipeline.study_catalog(spec)
    # The output set is opened before the search: a folder that cannot be
    # written, or outputs that exist without --force, are answered at once.
    clock = _Stages()
    with OutputSet(out, OUTPUT_FILES + tuple(export_names(["all"])), force, replace_set=True) as outputs:
        study = clock("reading", load_study, spec)
        result = clock("search", pipeline.search_study, study, progress)
        design = clock("design", pipeline.dimension, study, result)
        record, robot, sizing = clock("sizing", pipeline.finish, study, result, design, catalog, allow_shortfall)
        clock("plots", render_outputs, outputs.scratch, study, result, design, record)
        clock("exports", pipeline.render_robot, robot, sizing, ["all"], outputs.scratch, catalog)
        written = clock("writing", outputs.commit)
    mode = for_problem(spec)
    return OptimizeOutcome(study, result, design, out, tuple(written), sizing, mode.settled(result),
                           mode.optimality(result)["claim"], dict(clock.seconds))


class _Stages:
    """Calls a stage and adds its wall time under a name (seconds)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    def __call__(self, name: str, fn, *args):
        t0 = time.perf_counter()
        try:
            return fn(*args)
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0


def sweep(inputs: list[Path], overrides: Overrides, axes: dict[str, str], subjects: str = "all",
          out: Path | None = None, options=None, force: bool = False,
          progress: Callable[[int, int], None] | None = None):
    """Plan every case of a sweep (the problem's ``[sweep]`` table, then the
    axes given here, which win on the same key) and run the ones not stored
    yet (default folder ``results/<study>-sweep/``)."""
    spec = build_problem(inputs, overrides)
    if spec.search.spatial:
        raise ProblemError("sweep: 3D spines (search.axes) are not swept; run optimize for each case",
                           settings=("search.axes",))
    chosen = {a.key: a for a in axes_from_table(spec.sweep, "problem")}
    for key, text in axes.items():
        if text is not None:
            chosen[key] = parse_axis(key, text, AXIS_OPTIONS[key])
    if subjects not in ("all", "each"):
        raise ProblemError(f"sweep.subjects {subjects!r}: expected each or all", settings=("sweep.subjects",))
    if subjects == "each":
        chosen["subject"] = Axis("subject", tuple(dict.fromkeys(t.subject for t in spec.trials)))
    if spec.search.per_subject:
        raise ProblemError("sweep: search.per_subject is not swept; use sweep.subjects each",
                           settings=("search.per_subject", "sweep.subjects"))
    for_problem(spec).check(spec)
    cases = plan_cases(spec, list(chosen.values()))
    out = Path(out) if out is not None else Path("results") / file_stem(f"{spec.name}-sweep")
    return run_sweep(cases, out, options or SweepOptions(), progress, force)


@dataclass(frozen=True)
class ExportOutcome:
    robot: Robot
    sizing: Sizing
    out: Path
    written: tuple[Path, ...]


def export(kind: str, design_path: Path, out: Path | None = None, force: bool = False,
           catalog: Path | None = None, allow_shortfall: bool = False) -> ExportOutcome:
    """Write one kind of output (or ``all``) from a saved design.json, without
    refitting. ``out`` defaults to the design file's folder."""
    if kind not in EXPORT_KINDS:
        raise ProblemError(f"export kind {kind!r}: expected one of {', '.join(EXPORT_KINDS)}")
    robot = load_robot(design_path)
    out = Path(out) if out is not None else Path(design_path).parent
    with OutputSet(out, export_names([kind]), force) as outputs:
        cat = load_catalog(catalog if catalog is not None else robot.hardware.catalog)
        sizing = pipeline.sized(robot, cat, allow_shortfall)
        pipeline.render_robot(robot, sizing, [kind], outputs.scratch, cat)
        written = outputs.commit()
    return ExportOutcome(robot, sizing, out, tuple(written))


def inspect(paths: list[Path], markers: str | None = None, up: str = "auto", forward: str = "auto",
            fmt: str | None = None, units: str | None = None) -> list[dict]:
    """Describe recordings: markers, rate, frames, units, gaps; with
    ``markers``, also the sagittal plane, how it was oriented and each
    marker's planarity. The files are one person, as in ``optimize``."""
    if units is not None:
        try:
            check_units(units)
        except ValueError as exc:
            raise ProblemError(f"inspect.units {units!r}: {exc}", settings=("inspect.units",)) from None
    raw = [read_trial(p, fmt=fmt, units=units) for p in paths]
    out = [summarize(t) for t in raw]  # the file as it is, gaps and glitches included
    # Glitches are dropped (with optimize's warning) before the plane is
    # found, so that inspect shows the plane optimize will use.
    dropped = [drop_glitches(t, p.name) for p, t in zip(paths, raw)]
    trials = [t for t, _ in dropped]
    for info, (_, report) in zip(out, dropped):
        info["glitches"] = report.to_dict()
    if markers is None:
        return out
    points = parse_markers(markers)
    names = tuple(pt.name for pt in points)
    rest_s = ReferenceSpec().rest_seconds
    recordings = [Recording(p.stem, t, spine_positions(t, points), rest_frames(rest_s, t.rate_hz))
                  for p, t in zip(paths, trials)]
    options = PlaneOptions(up, forward, stop_if_undecided=False)
    per, keys, frames = orient_recordings(recordings, ["S1"] * len(recordings), "auto", options)
    base = resolve_base("auto", recordings)
    for info, rec, key in zip(out, recordings, keys):
        frame = frames[key]
        plan = planarity([frame], [rec.spine], names, options.planarity_warn_mm)
        info["plane"] = frame.to_dict()
        info["plane_per"] = per["S1"]
        info["base"] = base.to_dict()
        info["planarity"] = plan.rows()
        info["planar"] = plan.planar
        info["spine_length_mm"] = spine_length(frame.project(rec.spine)) * 1000
    return out
