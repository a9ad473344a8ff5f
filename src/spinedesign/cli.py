"""Command line: parse, call one library function, print.

Every error caused by the input ends as one line on stderr and exit code 2.
"""

from __future__ import annotations

import errno
import io
import json
import logging
import os
import signal
import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table
from rich.markup import escape as esc
from rich.text import Text

from spinedesign import __version__, api, interrupt
from spinedesign.errors import SolverError, SpineDesignError
from spinedesign.files.reading import excerpt
from spinedesign.robot.spatial_sizing import SpatialSizing

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Design simple robotic spines for androids from human motion capture.")


class _Tolerant(io.TextIOBase):
    """sys.stdout or sys.stderr (looked up at each write, so that captured
    streams work) for a console whose text is a courtesy: the outputs are
    written before it is printed, so a closed stream, a full device or a
    broken pipe must not turn a finished run into a failure (or a
    traceback). The first failure is remembered (:attr:`failure`) and the
    stream's file descriptor is pointed at the null device, so that nothing
    (Python's flush at exit included) writes to it again. A character the
    stream cannot encode (an ASCII or Latin-1 terminal) is written escaped."""

    def __init__(self, name: str) -> None:
        super().__init__()
        self._name = name
        self.failure: OSError | None = None

    def _stream(self):
        stream = getattr(sys, self._name)
        return getattr(stream, "rich_proxied_file", stream)  # the real stream behind a progress bar

    @property
    def encoding(self) -> str:  # rich draws tables in ASCII where the stream is not UTF-8
        return getattr(self._stream(), "encoding", None) or "utf-8"

    def isatty(self) -> bool:
        stream = self._stream()
        try:
            return stream is not None and not self.failure and stream.isatty()
        except (OSError, ValueError):
            return False

    def fileno(self) -> int:
        stream = self._stream()
        if stream is None:
            raise io.UnsupportedOperation("the stream was closed when the command started")
        return stream.fileno()

    def writable(self) -> bool:
        return True

    def write(self, text: str) -> int:
        stream = self._stream()
        if stream is None or self.failure:
            return len(text)  # closed when the process started (``>&-``), or failed already
        try:
            try:
                stream.write(text)
            except UnicodeEncodeError:
                encoding = self.encoding
                stream.write(text.encode(encoding, "backslashreplace").decode(encoding))
        except (OSError, ValueError) as exc:
            self._fail(stream, exc)
        return len(text)

    def flush(self) -> None:
        stream = self._stream()
        if stream is None or self.failure:
            return
        try:
            stream.flush()
        except (OSError, ValueError) as exc:
            self._fail(stream, exc)

    def _fail(self, stream, exc: Exception) -> None:
        self.failure = exc if isinstance(exc, OSError) else OSError(errno.EBADF, "the stream is closed")
        try:
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, stream.fileno())
            os.close(null)
        except (OSError, ValueError, AttributeError, io.UnsupportedOperation):
            pass  # no file descriptor (a captured stream): nothing flushes it at exit


_stdout, _stderr = _Tolerant("stdout"), _Tolerant("stderr")
out_console = Console(file=_stdout, emoji=False)
err_console = Console(file=_stderr, stderr=True, emoji=False)


def _name(text: object) -> str:
    """A name (a label, a file, a part) as the terminal may show it: as it is
    if printable, else quoted with its control characters escaped
    (:func:`~spinedesign.files.reading.excerpt`): a recording may carry
    labels such as ``ESC[2J`` that would clear the screen."""
    text = str(text)
    return text if text.isprintable() else excerpt(text)


def _line(text: str) -> str:
    """A line of text with every non-printable character (an ESC, a bidi
    override, a lone surrogate) as its escape: a path may hold anything."""
    return "".join(ch if ch.isprintable() else ascii(ch)[1:-1] for ch in text)


class _OneLine(logging.Handler):
    def emit(self, record: logging.LogRecord) -> None:
        _warn(record.getMessage())


def _warn(text: str) -> None:
    """One warning line; the text is printed as it is (no markup, no emoji codes)."""
    err_console.print(Text("warning:", style="yellow") + Text(f" {_line(text)}"), highlight=False, emoji=False,
                      soft_wrap=True)


def _setup_logging(verbose: bool) -> None:
    root = logging.getLogger("spinedesign")
    root.handlers[:] = [_OneLine()]
    root.setLevel(logging.INFO if verbose else logging.WARNING)
    root.propagate = False


#: The setting names that library messages use (see :mod:`spinedesign.errors`)
#: and the option that sets each here. A problem key is named by its dotted
#: key; an option that is no problem key by ``<group>.<option>``, the group
#: being the command that has it (``sweep.executor``) or, for an option of
#: several commands, what it is about (``output.force``, ``sizing.*``,
#: ``inputs.*``; ``problem.markers`` is the problem's top-level ``markers``).
FLAGS: dict[str, str] = {
    # problem keys
    "problem.markers": "--markers",
    "trials.units": "--units",
    "plane.up": "--up",
    "plane.forward": "--forward",
    "plane.base": "--base",
    "plane.per": "--plane-per",
    "reference.kind": "--reference",
    "reference.rest_seconds": "--rest-seconds",
    "constraints.max_joints": "--max-joints",
    "constraints.min_link_mm": "--min-link",
    "constraints.joint_range_deg": "--joint-range",
    "constraints.max_depth_mm": "--max-depth",
    "constraints.max_speed_deg_s": "--max-speed",
    "constraints.lateral_range_deg": "--lateral-range",
    "constraints.twist_range_deg": "--twist-range",
    "search.axes": "--axes",
    "problem.attach": "--attach",
    "search.mode": "--mode",
    "search.tolerance_pct": "--tolerance",
    "search.objective": "--objective",
    "search.smooth": "--smooth",
    "search.joints": "--joints",
    "search.verify": "--verify",
    "search.per_subject": "--per-subject",
    "search.time_limit_s": "--time-limit",
    "hardware.catalog": "--catalog",
    # options of several commands
    "inputs.subject_per_file": "--subject-per-file",
    "output.force": "--force",
    "sizing.allow_shortfall": "--allow-shortfall",
    # options of one command
    "inspect.units": "--units",
    "sweep.subjects": "--subjects",
    "sweep.executor": "--executor",
    "sweep.scheduler": "--scheduler",
    "animate.trial": "--trial",
    "animate.mp4": "--mp4",
    "study.trial": "--trial",
    "study.raters": "--raters",
    "study.seed": "--seed",
    "ratings.allow_missing": "--allow-missing",
}


def flagged(exc: SpineDesignError) -> str:
    """A library error's message as the command line says it: each setting
    the error names, by its flag (:data:`FLAGS`; see :meth:`SpineDesignError.shown`)."""
    return exc.shown(FLAGS)


@app.command()
def optimize(
    inputs: list[Path] = typer.Argument(None, help="One problem file (.toml), or recording files. "
                                                   "None: the bundled example study."),
    max_joints: Optional[int] = typer.Option(None, "--max-joints", help="Most movable joints to search [4]."),
    mode: Optional[str] = typer.Option(None, "--mode", help="design (free joint centres and link shapes, "
                                                            "whole-trajectory fit) or paper [design]."),
    joints: Optional[str] = typer.Option(None, "--joints", help="Fit this one structure instead of searching: "
                                                              "the top marker below each joint, e.g. SACR+T12."),
    max_depth: Optional[float] = typer.Option(None, "--max-depth", help="Joint centres at most this far in front "
                                                                       "of the marker line, mm [80]."),
    max_speed: Optional[float] = typer.Option(None, "--max-speed", help="Maximum joint speed, deg/s [none]."),
    smooth: Optional[float] = typer.Option(None, "--smooth", help="Weight of the temporal-smoothness term [0]."),
    objective: Optional[str] = typer.Option(None, "--objective", help="sum (every sample) or worst-trial "
                                                                      "(the worst trial's mean square) [sum]."),
    verify: Optional[bool] = typer.Option(None, "--verify/--no-verify", help="Multi-start check of each joint "
                                                                         "count's best structure; reports the gap."),
    per_subject: Optional[bool] = typer.Option(None, "--per-subject/--no-per-subject",
                                               help="Also fit the chosen structure to each subject alone."),
    time_limit: Optional[float] = typer.Option(None, "--time-limit", help="Stop the design search after this "
                                               "many seconds and report the proven gap per joint count [none]."),
    markers: Optional[str] = typer.Option(None, "--markers", help="Spine markers bottom to top, e.g. "
                                                                   "'SACR=mean(LPSI,RPSI),T10,C7'."),
    reference: Optional[str] = typer.Option(None, "--reference", help="Reference posture: mean, rest or "
                                                                       "static:FILE [rest]."),
    rest_seconds: Optional[float] = typer.Option(None, "--rest-seconds", help="Rest frames at each trial's start, s [0.5]."),
    min_link: Optional[float] = typer.Option(None, "--min-link", help="Minimum joint-to-joint distance, mm [100]."),
    joint_range: Optional[str] = typer.Option(None, "--joint-range", help="Joint range LO,HI in degrees, "
                                                                         "forward positive [-3,17]."),
    tolerance: Optional[float] = typer.Option(None, "--tolerance", help="Choose the fewest joints within this % "
                                                                         "of the best RMS [10]."),
    axes: Optional[str] = typer.Option(None, "--axes", help="Axes offered at every joint: flexion, lateral, "
                                       "twist (comma-separated); the search decides which each joint keeps "
                                       "[flexion: the planar spine]."),
    lateral_range: Optional[str] = typer.Option(None, "--lateral-range", help="3D: lateral bend range LO,HI in "
                                                "degrees, right positive [-10,10]."),
    twist_range: Optional[str] = typer.Option(None, "--twist-range", help="3D: axial twist range LO,HI in "
                                              "degrees, left positive [-15,15]."),
    attach: Optional[str] = typer.Option(None, "--attach", help="3D: off-midline markers on a link, e.g. "
                                         "'LPSI,RPSI:base; LSHO,RSHO:top' (LINK: base, top or a spine marker)."),
    up: Optional[str] = typer.Option(None, "--up", help="Lab up axis (+z, -y, ...) or auto."),
    forward: Optional[str] = typer.Option(None, "--forward", help="Lab axis that forward points toward, or auto."),
    base: Optional[str] = typer.Option(None, "--base", help="auto (follow when the bottom marker travels over "
                                                            "30 mm), fixed (at the bottom marker's reference "
                                                            "position) or follow (moves with it) [auto]."),
    plane_per: Optional[str] = typer.Option(None, "--plane-per", help="Estimate the sagittal plane per subject, "
                                                                      "trial or study, or auto (per subject unless "
                                                                      "its trials are placed differently) [auto]."),
    units: Optional[str] = typer.Option(None, "--units", help="Length unit of the recording files: mm, cm, m, in, "
                                                              "ft, or metres per file unit (e.g. 0.056444) "
                                                              "[as the files state]."),
    subject_per_file: bool = typer.Option(False, "--subject-per-file", help="Each recording file is another "
                                                                            "person [all files are one person]."),
    catalog: Optional[Path] = typer.Option(None, "--catalog", help="Parts catalogue CSV for the actuator sizing "
                                                                   "and the BOM [the shipped one]."),
    allow_shortfall: bool = typer.Option(False, "--allow-shortfall", help="Write the outputs even if no catalogue "
                                                                         "part meets a joint's needs (flagged)."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder [results/<study>/]."),
    force: bool = typer.Option(False, "--force", help="Overwrite existing outputs."),
    verbose: bool = typer.Option(False, "--verbose", "-v"),
) -> None:
    """Find how many joints the spine needs and where to put them; write the
    design, its spec sheet, BOM, robot models and trajectories."""
    _setup_logging(verbose)
    overrides = api.Overrides(markers=markers, max_joints=max_joints, min_link_mm=min_link,
                              joint_range=joint_range, reference=reference,
                              rest_seconds=rest_seconds, up=up, forward=forward, base=base, plane_per=plane_per,
                              units=units, subject_per_file=subject_per_file or None, tolerance_pct=tolerance,
                              mode=mode, max_depth_mm=max_depth, max_speed_deg_s=max_speed,
                              smooth=smooth, objective=objective, joints=joints, verify=verify,
                              per_subject=per_subject, time_limit_s=time_limit, catalog=str(catalog) if catalog is not None else None,
                              axes=axes, lateral_range=lateral_range, twist_range=twist_range, attach=attach)
    spec = api.build_problem(list(inputs or []), overrides)
    bar = _LazyBar()
    try:
        outcome = api.optimize(spec, out, force, progress=bar.update, allow_shortfall=allow_shortfall)
    finally:
        bar.close()
    _print_summary(outcome)


class _LazyBar:
    """A progress bar that appears with the first report, so that an error
    before the search prints nothing but its one line."""

    def __init__(self, what: str = "fitting structures", eta: bool = False) -> None:
        self._bar: Progress | None = None
        self._task = None
        self._what = what
        self._eta = eta

    def update(self, done: int, total: int) -> None:
        if self._bar is None and not err_console.is_terminal:
            return  # a bar drawn into a pipe or a log file leaves a stray blank line there
        if self._bar is None:
            columns = [TextColumn(self._what), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                       TimeElapsedColumn()] + ([TextColumn("ETA"), TimeRemainingColumn()] if self._eta else [])
            self._bar = Progress(*columns, console=err_console, transient=True)
            self._bar.start()
            self._task = self._bar.add_task("fit", total=total)
        self._bar.update(self._task, completed=done, total=total)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()


def _print_summary(o: api.OptimizeOutcome) -> None:
    r, d = o.result, o.design
    n_frames = sum(t.xy.shape[0] for t in o.study.trials)
    mode = o.study.spec.search.mode
    settled = " (" + ", ".join(f"{v} {k}" for k, v in o.settled.items() if v) + ")" if o.settled else ""
    out_console.print(f"[bold]{esc(_name(o.study.name))}[/] ({mode} mode): {len(o.study.trials)} trial(s), {n_frames} frames, "
                      f"{len(o.study.marker_names)} markers; {len(r.scores)} structures{settled} "
                      f"in {r.elapsed_s:.2f} s")
    for line in api.orientation_lines(o.study):
        out_console.print(_line(line), markup=False, highlight=False)
    table = Table(title="best structure per joint count", title_justify="left")
    for col in ("n_joints", "joints", "rms_mm", "max_mm"):
        table.add_column(col, justify="right" if col != "joints" else "left")
    for n, s in sorted(r.best.items()):
        mark = " *" if s.structure == r.chosen.structure else ""
        table.add_row(str(n), esc(_name(s.label)) + mark, f"{s.fit.rms_m * 1000:.3f}", f"{s.fit.max_m * 1000:.2f}")
    out_console.print(table)
    links = ", ".join(f"{esc(_name(link.start))}-{esc(_name(link.end))} {link.length_m * 1000:.0f} mm" for link in d.links)
    out_console.print(f"design: {len(d.joints)} joint(s) at [bold]{esc(_name(d.label))}[/], RMS {d.rms_m * 1000:.3f} mm; "
                      f"links {links}")
    if o.optimality:
        out_console.print(f"optimality: {o.optimality}", markup=False, highlight=False)
    if o.sizing is not None:
        _print_sizing(o.sizing)
    out_console.print(f"wrote {len(o.written)} files to {_name(o.out)}/", markup=False)
    if o.timings_s:
        parts = ", ".join(f"{k} {v:.2f} s" for k, v in o.timings_s.items())
        out_console.print(f"time: {parts}", markup=False, highlight=False)


def _print_sizing(sizing) -> None:
    if isinstance(sizing, SpatialSizing):
        _print_axis_sizing(sizing)
        return
    table = Table(title="actuators (bore / lever / stroke)", title_justify="left")
    for col in ("joint", "cylinder", "lever_mm", "stroke_mm", "needs_met"):
        table.add_column(col)
    for s in sizing.joints:
        table.add_row(esc(_name(f"{s.joint} ({s.site})")), esc(_name(s.cylinder.part)), f"{s.lever.lever_arm_mm:g}",
                      f"{s.stroke_needed_m * 1000:.1f} of {s.cylinder.stroke_mm:g}", "yes" if s.ok else "NO")
    out_console.print(table)
    for text in sizing.shortfalls:
        _warn(text)


def _print_axis_sizing(sizing: SpatialSizing) -> None:
    table = Table(title="actuators per axis", title_justify="left")
    for col in ("joint", "axis", "mechanism", "part", "torque_n_m", "needs_met"):
        table.add_column(col)
    for s in sizing.axes:
        table.add_row(esc(_name(f"{s.joint} ({s.site})")), s.axis, s.mechanism, esc(_name(s.part or "-")),
                      f"{s.torque_needed_n_m:.2f} of {s.torque_available_n_m:.2f}", "yes" if s.needs_met else "NO")
    out_console.print(table)
    for text in sizing.shortfalls:
        _warn(text)


@app.command()
def export(
    kind: str = typer.Argument(..., help="spec, bom, links, urdf, mjcf, osim, trajectories or all."),
    design: Path = typer.Argument(..., help="A design.json written by spinedesign optimize."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder [the design file's folder]."),
    catalog: Optional[Path] = typer.Option(None, "--catalog", help="Parts catalogue CSV [the design's, else "
                                                                   "the shipped one]."),
    allow_shortfall: bool = typer.Option(False, "--allow-shortfall", help="Write even if no catalogue part meets "
                                                                         "a joint's needs (flagged)."),
    force: bool = typer.Option(False, "--force", help="Overwrite existing outputs."),
) -> None:
    """Write manufacturing outputs from a saved design, without refitting."""
    _setup_logging(False)
    o = api.export(kind, design, out, force, catalog, allow_shortfall)
    _print_sizing(o.sizing)
    out_console.print(f"wrote {len(o.written)} outputs to {_name(o.out)}/: {', '.join(p.name for p in o.written)}",
                      markup=False)


@app.command()
def inspect(
    files: list[Path] = typer.Argument(..., help="Recording files."),
    markers: Optional[str] = typer.Option(None, "--markers", help="Spine markers bottom to top: also report "
                                                                   "the sagittal plane and planarity."),
    up: str = typer.Option("auto", "--up"),
    forward: str = typer.Option("auto", "--forward"),
    units: Optional[str] = typer.Option(None, "--units", help="Length unit of the files: mm, cm, m, in, ft, or "
                                                              "metres per file unit."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """List markers, rate, frames, units, gaps and planarity of recordings."""
    _setup_logging(False)
    infos = api.inspect(list(files), markers, up, forward, units=units)
    if as_json:
        text = json.dumps(infos, ensure_ascii=False)
        # JSON escapes C0 controls but not DEL, C1 controls, bidi overrides or
        # lone surrogates: a file carrying them is printed in ASCII instead.
        out_console.print_json(text, ensure_ascii=not text.isprintable())
        return
    for info in infos:
        out_console.print(f"[bold]{esc(_name(info['source']))}[/]: {info['format']}, {info['n_frames']} frames at "
                          f"{info['rate_hz']:g} Hz ({info['duration_s']:.2f} s), units {info['file_units']}, "
                          f"up {info['up_axis'] or 'not stated'}, {info['n_markers']} markers, "
                          f"{info['missing_fraction'] * 100:.1f}% missing")
        table = Table(show_edge=False)
        for col in ("marker", "missing_%", "longest_gap_s"):
            table.add_column(col)
        for lab, m in info["markers"].items():
            table.add_row(esc(_name(lab)), f"{m['missing_fraction'] * 100:.1f}", f"{m['longest_gap_s']:.3f}")
        out_console.print(table)
        if "planarity" in info:
            verdict = "planar" if info["planar"] else "NOT planar"
            plane = info["plane"]
            decided = (f"UNDECIDED: {plane['orientation'].get('problem')}; optimize will ask for --forward"
                       if plane["forward_source"] == "undecided" else
                       f"decided by {plane['forward_source']}; {plane['orientation'].get('agreement', '')}")
            out_console.print(f"sagittal plane: forward {plane['forward']} ({decided}), up {plane['up']} "
                              f"({plane['up_source']}); base {info['base']['kind']} (bottom marker travels "
                              f"{info['base']['bottom_travel_mm']:.0f} mm); {verdict} relative to the base; "
                              f"spine length {info['spine_length_mm']:.0f} mm", markup=False)
            for row in info["planarity"]:
                out_console.print(f"  {_name(row['marker'])}: out-of-plane RMS {row['out_of_plane_rms_mm']:.1f} mm, "
                                  f"in-plane range {row['in_plane_range_mm']:.0f} mm", markup=False)


@app.command()
def sweep(
    inputs: list[Path] = typer.Argument(None, help="One problem file (.toml), or recording files. "
                                                   "None: the bundled example study."),
    max_joints: Optional[str] = typer.Option(None, "--max-joints", help="Joint counts to search, e.g. 1..6."),
    min_link: Optional[str] = typer.Option(None, "--min-link", help="Minimum link lengths, mm, e.g. 60:140:20 "
                                                                    "(inclusive) or 80,100."),
    joint_range: Optional[str] = typer.Option(None, "--joint-range", help="Joint ranges in degrees, "
                                                                         "e.g. \"-3,17;-5,20;-10,30\"."),
    max_depth: Optional[str] = typer.Option(None, "--max-depth", help="Design mode: maximum centre depths, mm."),
    tolerance: Optional[str] = typer.Option(None, "--tolerance", help="Choice tolerances, %."),
    subjects: str = typer.Option("all", "--subjects", help="all (pooled) or each (every subject alone)."),
    mode: Optional[str] = typer.Option(None, "--mode", help="design or paper [design]."),
    executor: str = typer.Option("local", "--executor", help="local (a process pool) or dask."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="A Dask scheduler, tcp://HOST:PORT "
                                                                      "(implies --executor dask)."),
    workers: Optional[int] = typer.Option(None, "--workers", min=1, help="Local worker processes [all cores]."),
    share: bool = typer.Option(True, "--share/--no-share", help="Share one search among cases that differ "
                                                                "only in settings applied after the fit."),
    markers: Optional[str] = typer.Option(None, "--markers", help="Spine markers bottom to top."),
    reference: Optional[str] = typer.Option(None, "--reference", help="mean, rest or static:FILE [rest]."),
    max_speed: Optional[float] = typer.Option(None, "--max-speed", help="Maximum joint speed, deg/s."),
    smooth: Optional[float] = typer.Option(None, "--smooth", help="Temporal-smoothness weight [0]."),
    objective: Optional[str] = typer.Option(None, "--objective", help="sum or worst-trial [sum]."),
    up: Optional[str] = typer.Option(None, "--up"),
    forward: Optional[str] = typer.Option(None, "--forward"),
    base: Optional[str] = typer.Option(None, "--base", help="auto, fixed or follow [auto]."),
    plane_per: Optional[str] = typer.Option(None, "--plane-per", help="auto, subject, trial or study [auto]."),
    units: Optional[str] = typer.Option(None, "--units", help="Length unit of the recording files."),
    subject_per_file: bool = typer.Option(False, "--subject-per-file",
                                          help="Each recording file is another person."),
    catalog: Optional[Path] = typer.Option(None, "--catalog", help="Parts catalogue CSV."),
    out: Optional[Path] = typer.Option(None, "--out", help="Sweep folder [results/<study>-sweep/]; a sweep "
                                                           "started again there skips every finished case."),
    force: bool = typer.Option(False, "--force", help="Forget the stored cases and compute every case again."),
) -> None:
    """Run optimize over a grid of constraints, in parallel and resumably."""
    _setup_logging(False)
    overrides = api.Overrides(markers=markers, reference=reference, up=up, forward=forward, base=base,
                              plane_per=plane_per, units=units, subject_per_file=subject_per_file or None,
                              mode=mode, max_speed_deg_s=max_speed, smooth=smooth,
                              objective=objective, catalog=str(catalog) if catalog is not None else None)
    axes = {"constraints.max_joints": max_joints, "constraints.min_link_mm": min_link,
            "constraints.joint_range_deg": joint_range, "constraints.max_depth_mm": max_depth,
            "search.tolerance_pct": tolerance}
    options = api.SweepOptions(executor=executor, scheduler=scheduler, share=share, names=FLAGS,
                           **({"workers": workers} if workers else {}))
    bar = _LazyBar("cases", eta=True)
    try:
        o = api.sweep(list(inputs or []), overrides, axes, subjects, out, options, force, bar.update)
    finally:
        bar.close()
    status = o.table["status"].value_counts().to_dict()
    searches = f"{o.units} search{'es' if o.units != 1 else ''}"
    out_console.print(f"sweep: {len(o.cases)} cases in {searches}; {o.reused} already done, "
                      f"{o.computed} computed in {o.elapsed_s:.1f} s; "
                      + ", ".join(f"{v} {k}" for k, v in sorted(status.items())), markup=False)
    for text in o.warnings[:10]:
        _warn(text)
    for row in o.table[o.table.status != "ok"].head(5).itertuples():
        _warn(f"case {row.case}: {row.status}: {row.reason}")
    out_console.print(f"wrote {', '.join(p.name for p in o.written)} and cases/ to {_name(o.written[0].parent)}/",
                      markup=False)


@app.command()
def animate(
    design: Path = typer.Argument(..., help="A design.json written by spinedesign optimize."),
    trial: Optional[list[str]] = typer.Option(None, "--trial", help="Animate this trial (repeatable) [all]."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder [animations/ beside the design]."),
    fps: float = typer.Option(30.0, "--fps", min=1.0, max=120.0, help="Frames per second of the animations."),
    mp4: Optional[bool] = typer.Option(None, "--mp4/--no-mp4", help="Also write MP4 [when ffmpeg exists]."),
    force: bool = typer.Option(False, "--force", help="Overwrite existing outputs."),
) -> None:
    """Line animations of measured vs robot motion (Fig. 9) and stroboscopes (Fig. 12)."""
    _setup_logging(False)
    written = api.write_animations(design, out, list(trial or []), fps, force, mp4)
    out_console.print(f"wrote {len(written)} files to {_name(written[0].parent)}/", markup=False)


@app.command()
def study(
    design: Path = typer.Argument(..., help="A design.json written by spinedesign optimize."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder [study/ beside the design]."),
    seed: int = typer.Option(0, "--seed", help="Seed of the randomised presentation order."),
    raters: int = typer.Option(5, "--raters", help="Rows of the rating sheet: one block per rater."),
    trial: Optional[list[str]] = typer.Option(None, "--trial", help="Stimulus trial (repeatable) [the first "
                                                                    "trial of each motion]."),
    fps: float = typer.Option(30.0, "--fps", min=1.0, max=120.0),
    force: bool = typer.Option(False, "--force", help="Overwrite existing outputs."),
) -> None:
    """Prepare an impression study: blinded stimuli of the original motion and
    the best model per joint count, a rating sheet (7 SD pairs, 1-7) and its key."""
    _setup_logging(False)
    written = api.prepare_study(design, out, seed, raters, list(trial or []), fps, force)
    n = len(list((written[0]).glob("*.gif")))
    out_console.print(f"wrote {n} stimuli, the rating sheet and its key (keep key.csv from the raters) "
                      f"to {_name(written[0].parent)}/", markup=False)


@app.command()
def ratings(
    sheets: list[Path] = typer.Argument(..., help="Filled rating sheets (.csv or .xlsx)."),
    key: Optional[Path] = typer.Option(None, "--key", help="The study's key.csv [key.csv beside the first sheet]."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder [beside the first sheet]."),
    allow_missing: bool = typer.Option(False, "--allow-missing", help="Drop blank scores instead of failing."),
    force: bool = typer.Option(False, "--force", help="Overwrite existing outputs."),
) -> None:
    """Analyse filled rating sheets: box plots (Fig. 10), Friedman and
    Holm-corrected pairwise Wilcoxon tests with effect sizes."""
    _setup_logging(False)
    first = Path(sheets[0])
    analysis, written = api.analyse_ratings(list(sheets), key or first.parent / "key.csv",
                                              out or first.parent, force, allow_missing)
    table = Table(title="Friedman test per scale", title_justify="left")
    for col in ("scale", "n_blocks", "chi2", "p", "kendall_w"):
        table.add_column(col)
    for row in analysis.friedman.itertuples():
        table.add_row(esc(_name(row.scale)), str(row.n_blocks), f"{row.chi2:.2f}", f"{row.p:.3g}", f"{row.kendall_w:.2f}")
    out_console.print(table)
    out_console.print(f"wrote {len(written)} files to {_name(written[0].parent)}/", markup=False)


@app.command()
def version() -> None:
    """Print the version."""
    out_console.print(__version__)


def main(argv: list[str] | None = None) -> int:
    """Entry point: one line and exit code 2 for every input error; one line
    and 130 (Ctrl-C) or 143 (SIGTERM) when stopped. What is printed cannot
    change the exit code: see :class:`_Tolerant`."""
    _stdout.failure = _stderr.failure = None
    _fill_closed_descriptors()
    try:
        with interrupt.handlers():
            code = _run(argv)
    except interrupt.Interrupted as exc:
        err_console.print(exc.line(), highlight=False, markup=False, emoji=False, soft_wrap=True)
        code = exc.exit_code
    _stdout.flush()
    failure = _stdout.failure
    if failure is not None and failure.errno != errno.EPIPE:  # a reader that went away asked for no more
        _warn(f"could not print to standard output ({failure.strerror or failure})")
    return code


def _fill_closed_descriptors() -> None:
    """Point a closed standard output or error (``>&-``) at the null device,
    so that no file opened later takes its number and receives what a
    library or a subprocess (ffmpeg) writes there."""
    for fd in (1, 2):
        try:
            os.fstat(fd)
        except OSError:
            null = os.open(os.devnull, os.O_WRONLY)
            if null != fd:
                os.dup2(null, fd)
                os.close(null)


def _run(argv: list[str] | None) -> int:
    try:
        app(args=argv, standalone_mode=False)
    except SpineDesignError as exc:
        _error(flagged(exc))
        return 2
    except (typer.Abort, KeyboardInterrupt):  # a SIGINT that arrived before the handlers
        raise interrupt.Interrupted(signal.SIGINT) from None
    except typer.TyperException as exc:  # usage errors: unknown option, bad value
        message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
        if type(exc).__name__ == "NoArgsIsHelpError" or not message.strip():
            return 0  # the help is printed already
        _error(message)
        return 2
    except SolverError as exc:
        _error(f"internal solver failure, nothing was written: {exc}")
        return 1
    return 0


def _error(text: str) -> None:
    err_console.print(f"spinedesign: error: {_line(' '.join(text.split()))}", highlight=False, markup=False, emoji=False,
                      soft_wrap=True)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
