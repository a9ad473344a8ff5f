"""Constraint sweeps: one optimize per combination of settings, sharing work,
in parallel, resumable.

A sweep is a base problem and axes: dotted problem keys (such as
``constraints.min_link_mm``) with the values to try, plus ``subject`` to run
every subject alone. Every combination is a *case*; its id is the hash of its
whole problem and of the bytes of every file it reads (recordings, static
reference, parts catalogue), so the same case has the same id only while its
inputs are the same: a sweep resumed after a recording or the catalogue
changed computes its cases again.

Shared work. Cases that differ only in settings applied after the fit share
one search, a *unit*: the joint count searched (each count is searched on its
own, so a search to 6 joints holds the searches to 1..5), the choice
tolerance, the hardware (sizing only) and, in paper mode, the minimum link
(paper-mode fits do not depend on it; feasibility is flagged from the joint
spacing afterwards, see :func:`spinedesign.modes.paper.search.rescore`). Within a worker
process the loaded study is reused by every unit that reads the same data.

Running. Units go to a local process pool (default: one worker per core) or
to a Dask distributed cluster. Each finished case is stored at once, atomically,
as ``cases/<id>.json``; a sweep started again skips every stored case, so a
killed sweep loses nothing it had finished. A stored case is checked when it
is read (:class:`_OkRecord`, :class:`_FailedRecord`); one that is not what a
sweep writes (cut short, edited, forged) is computed again, with a warning.
A case that fails (infeasible constraints, a solver failure) is stored with
its reason and does not stop the others. The table is built from the stored cases in plan order, so it is
the same whatever the executor and the number of workers.
"""

from __future__ import annotations

import copy
import hashlib
import json
import logging
import math
import os
import re
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from itertools import product
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import pandas as pd
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, field_validator, model_validator

from spinedesign import __version__, interrupt, pipeline
from spinedesign.errors import InfeasibleError, ProblemError, SolverError, SpineDesignError, one_line
from spinedesign.files.atomic import atomic_write_text
from spinedesign.files.digest import read_sha256
from spinedesign.files.names import csv_frame
from spinedesign.files.transaction import OutputSet
from spinedesign.modes import of as mode_of
from spinedesign.modes.base import ModeResult
from spinedesign.robot.description import Robot
from spinedesign.robot.sizing import Sizing, bom_lines, default_catalog_path, payload_kg
from spinedesign.study.problem import ProblemSpec, parse_joint_range, problem_from_dict
from spinedesign.study.study import Study, load_study
from spinedesign.sweep import plots as sweep_plots

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------- #
# Axes and their values
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class Axis:
    """One swept setting: a dotted problem key (or ``subject``) and its values;
    ``option`` is where they were given (``--min-link``, ``<file>: sweep.<key>``), for messages."""

    key: str
    values: tuple
    option: str = field(default="", compare=False)

    @property
    def column(self) -> str:
        return self.key.rsplit(".", 1)[-1]


#: Most values one axis may have, and most cases a sweep may plan. Counted
#: before anything is expanded; a sweep of 10,000 cases already takes hours.
MAX_AXIS_VALUES = 1000
MAX_CASES = 10_000


def _too_many(option: str, text: str, count: float) -> ProblemError:
    shown = f"{count:.3g}" if count >= 1e6 else f"{int(count)}"
    return ProblemError(f"{option} {text!r}: {shown} values; an axis takes at most {MAX_AXIS_VALUES}",
                        settings=(option,))


def parse_values(text: str, option: str, integer: bool = False) -> tuple:
    """``A..B`` (integers A to B), ``A:B:STEP`` (inclusive), ``x,y,z`` or one
    value, as numbers: finite, and at most :data:`MAX_AXIS_VALUES` of them
    (counted before they are made). ``option``: the setting, or where the
    values were given, for messages."""
    text = str(text).strip()
    try:
        if ".." in text and integer:
            a, b = (int(v) for v in text.split(".."))
            if b - a + 1 > MAX_AXIS_VALUES:
                raise _too_many(option, text, b - a + 1)
            values = tuple(range(a, b + 1))
        elif ":" in text:
            a, b, step = (float(v) for v in text.split(":"))
            if not all(np.isfinite((a, b, step))):
                raise ProblemError(f"{option} {text!r}: A, B and STEP must be finite numbers", settings=(option,))
            if step <= 0 or b < a:
                raise ValueError
            count = np.floor((b - a) / step + 1e-9) + 1
            if not count <= MAX_AXIS_VALUES:  # also catches a count that overflowed to inf
                raise _too_many(option, text, count)
            values = tuple(float(round(a + k * step, 9)) for k in range(int(count)))
        else:
            parts = text.split(",")
            if len(parts) > MAX_AXIS_VALUES:
                raise _too_many(option, text, len(parts))
            values = tuple(float(v) for v in parts)
    except ValueError:
        raise ProblemError(f"{option} {text!r}: expected A..B, A:B:STEP (inclusive) or a list x,y,z",
                           settings=(option,)) from None
    if not all(np.isfinite(values)):
        raise ProblemError(f"{option} {text!r}: every value must be a finite number", settings=(option,))
    if integer:
        if any(v != int(v) for v in values):
            raise ProblemError(f"{option} {text!r}: expected whole numbers", settings=(option,))
        values = tuple(int(v) for v in values)
    if not values:
        raise ProblemError(f"{option} {text!r}: no values", settings=(option,))
    return values


def parse_ranges(text: str, option: str = "constraints.joint_range_deg") -> tuple:
    """``LO,HI;LO,HI;...`` in degrees: finite, at most :data:`MAX_AXIS_VALUES` ranges."""
    parts = str(text).split(";")
    if len(parts) > MAX_AXIS_VALUES:
        raise _too_many(option, text, len(parts))
    return tuple(list(parse_joint_range(part, option, text)) for part in parts)


#: The command line's sweep options and the problem keys they sweep.
AXIS_OPTIONS = {"constraints.max_joints": "--max-joints", "constraints.min_link_mm": "--min-link",
                "constraints.joint_range_deg": "--joint-range", "constraints.max_depth_mm": "--max-depth",
                "search.tolerance_pct": "--tolerance"}


def parse_axis(key: str, text: str, option: str) -> Axis:
    """An axis written as text: joint ranges ``LO,HI;...``, joint counts as
    whole numbers, anything else as numbers (see :func:`parse_values`)."""
    if key == "constraints.joint_range_deg":
        return Axis(key, parse_ranges(text, option), option)
    return Axis(key, parse_values(text, option, integer=key == "constraints.max_joints"), option)


def axes_from_table(table: dict[str, Any], where: str) -> list[Axis]:
    """A problem file's ``[sweep]`` table: dotted key -> list, or a range string."""
    axes = []
    for key, value in table.items():
        option = f"{where}: sweep.{key}"
        if isinstance(value, str):
            axes.append(parse_axis(key, value, option))
        elif isinstance(value, list) and value:
            if len(value) > MAX_AXIS_VALUES:
                raise ProblemError(f"{option}: {len(value)} values; an axis takes at most {MAX_AXIS_VALUES}")
            axes.append(Axis(key, tuple(value), option))
        else:
            raise ProblemError(f"{option}: expected a list of values or a range string")
    return axes


# --------------------------------------------------------------------------- #
# Cases and units
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class Case:
    """One combination: its index in the plan, id, swept values, problem
    and the digests of its input files (see :func:`input_digests`)."""

    index: int
    id: str
    params: dict
    raw: dict
    inputs: dict = field(default_factory=dict, compare=False)


@dataclass(frozen=True)
class Unit:
    """Cases that share one search; ``raw`` is the problem searched."""

    key: str
    raw: dict
    cases: tuple[Case, ...]


def _set(raw: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    node = raw
    for p in parts[:-1]:
        if not isinstance(node.get(p), dict):
            raise ProblemError(f"sweep: {key!r} is not a problem key")
        node = node[p]
    if parts[-1] not in node:
        raise ProblemError(f"sweep: {key!r} is not a problem key")
    node[parts[-1]] = value


def _canonical(raw: dict) -> str:
    return json.dumps(raw, sort_keys=True, separators=(",", ":"))


def input_digests(spec: ProblemSpec, memo: dict[str, str | None]) -> dict:
    """The SHA-256 of every file whose bytes shape a case's result: each
    trial's recording, the static reference (if any) and the parts catalogue
    (the shipped one by default). ``memo`` (path -> digest) reads each file
    once per sweep; an unreadable file is None (its case fails, and is
    computed again once the file can be read)."""

    def digest(path: Path) -> str | None:
        key = str(path)
        if key not in memo:
            memo[key] = read_sha256(path)
        return memo[key]

    catalog = spec.resolve(spec.hardware.catalog) if spec.hardware.catalog else default_catalog_path()
    files: dict[str, Any] = {"trials": [digest(spec.resolve(t.file)) for t in spec.trials],
                             "catalog": digest(catalog)}
    if spec.reference.static_file:
        files["static"] = digest(spec.resolve(spec.reference.static_file))
    return files


def plan_cases(base: ProblemSpec, axes: list[Axis]) -> list[Case]:
    """Every combination of the axes' values, in order, each a validated
    problem (a bad value ends with one line naming the option or key), with
    an id hashing the problem and its input files' contents (see
    :func:`input_digests`). At most :data:`MAX_CASES` combinations, counted
    before they are made."""
    n_cases = math.prod(len(a.values) for a in axes)
    if n_cases > MAX_CASES:
        sizes = " x ".join(f"{len(a.values)} ({a.option or a.key})" for a in axes)
        raise ProblemError(f"sweep: {sizes} = {n_cases:,} cases; a sweep plans at most {MAX_CASES:,}")
    base_raw = base.model_dump(mode="json")
    base_raw["sweep"] = {}
    subjects = list(dict.fromkeys(t.subject for t in base.trials))
    cases, seen = [], set()
    memo: dict[str, str | None] = {}
    for combo in product(*[a.values for a in axes]):
        raw = copy.deepcopy(base_raw)
        params = {}
        for axis, value in zip(axes, combo):
            params[axis.key] = value
            if axis.key == "subject":
                if value not in subjects:
                    raise ProblemError(f"sweep subject {value!r}: not a subject of the study")
                raw["trials"] = [t for t in raw["trials"] if t["subject"] == value]
                raw["name"] = f"{base_raw['name']}-{value}"
            else:
                _set(raw, axis.key, value)
        shown = ", ".join(f"{k}={v}" for k, v in params.items())
        flags = {a.key: f"{a.option} {_typed(v)}" for a, v in zip(axes, combo) if a.option}
        spec = problem_from_dict(raw, where=f"sweep case ({shown})", flags=flags)
        raw = spec.record()  # as design.json records it
        inputs = input_digests(spec, memo)
        case_id = hashlib.sha256(_canonical({"problem": raw, "inputs": inputs}).encode()).hexdigest()[:16]
        if case_id in seen:
            continue
        seen.add(case_id)
        cases.append(Case(len(cases), case_id, params, raw, inputs))
    return cases


def _typed(value: Any) -> str:
    """One swept value as a message shows it: 120, 1e+09, -3,17."""
    if isinstance(value, (list, tuple)):
        return ",".join(_typed(v) for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def plan_units(cases: list[Case], share: bool = True) -> list[Unit]:
    """Group the cases that can share one search (see the module docstring)."""
    groups: dict[str, list[Case]] = {}
    for case in cases:
        if not share:
            groups[case.id] = [case]
            continue
        shared = mode_of(case.raw["search"]["mode"]).post_fit_keys
        key_raw = copy.deepcopy(case.raw)
        for key in shared:
            _set(key_raw, key, None)
        key_raw["hardware"] = None
        key_raw["name"] = None
        key = hashlib.sha256(_canonical(key_raw).encode()).hexdigest()[:16]
        groups.setdefault(key, []).append(case)
    units = []
    for key, members in groups.items():
        raw = copy.deepcopy(members[0].raw)
        raw["constraints"]["max_joints"] = max(c.raw["constraints"]["max_joints"] for c in members)
        raw["constraints"]["min_link_mm"] = min(c.raw["constraints"]["min_link_mm"] for c in members)
        units.append(Unit(key, raw, tuple(members)))
    return units


# --------------------------------------------------------------------------- #
# Running one unit (in a worker process)
# --------------------------------------------------------------------------- #
_DATA_KEYS = ("markers", "trials", "plane", "reference", "base_dir")


@lru_cache(maxsize=8)
def _loaded(data_json: str, digests: str) -> Study:
    return load_study(problem_from_dict(json.loads(data_json)))


def _study(spec: ProblemSpec, inputs: dict | None = None):
    """The study of ``spec``, its data read once per process for every unit
    that shares it and the same recordings' bytes (``inputs``: the digests
    the sweep planned with; a recording changed between two sweeps in one
    process is read again)."""
    raw = spec.model_dump(mode="json")
    digests = _canonical({k: v for k, v in (inputs or {}).items() if k != "catalog"})
    return _loaded(_canonical({k: raw[k] for k in _DATA_KEYS}), digests).with_settings(spec)


class _Collect(logging.Handler):
    """Keeps a worker's warnings (a data file's planarity, say) for the
    records, so that the sweep reports each once instead of every worker
    printing its own."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def run_unit(payload: dict) -> list[dict]:
    """Search once for a unit and finish each of its cases; every case comes
    back as a record (ok, infeasible or failed, with the reason, and the
    warnings raised on the way)."""
    root = logging.getLogger("spinedesign")
    handler, propagate, saved = _Collect(), root.propagate, root.handlers[:]
    root.handlers[:] = [handler]  # run in the sweep's own process too, nothing is printed twice
    root.propagate = False
    try:
        records = _run_unit(payload)
    finally:
        root.handlers[:] = saved
        root.propagate = propagate
    warnings = list(dict.fromkeys(handler.messages))
    for r in records:
        r["warnings"] = warnings
    return records


def _run_unit(payload: dict) -> list[dict]:
    t0 = time.perf_counter()
    cases, names = payload["cases"], payload.get("names", {})
    try:
        study = _study(problem_from_dict(payload["raw"]), payload.get("inputs"))
        result = _search_unit(study)
    except (SpineDesignError, SolverError) as exc:
        return [_failure(c, exc, time.perf_counter() - t0, names=names) for c in cases]
    except Exception as exc:  # a bug must not stop the other cases; it is recorded with its type
        return [_failure(c, exc, time.perf_counter() - t0, unexpected=True) for c in cases]
    search_s = time.perf_counter() - t0
    out = []
    shared: dict = {}  # verified structures and catalogues, reused by the unit's cases
    for c in cases:
        t1 = time.perf_counter()
        try:
            record = _finish_case(study, result, c, shared)
        except (SpineDesignError, SolverError) as exc:
            record = _failure(c, exc, 0.0, names=names)
        except Exception as exc:
            record = _failure(c, exc, 0.0, unexpected=True)
        record["seconds"] = {"unit_search": round(search_s, 3), "case": round(time.perf_counter() - t1, 3)}
        out.append(record)
    return out


def _search_unit(study: Study) -> ModeResult:
    """The unit's search at the most joints its constraints admit."""
    spec = study.spec
    most = mode_of(spec.search.mode).most_joints(study)
    if most < 1:
        raise InfeasibleError(f"constraints.min_link_mm {spec.constraints.min_link_mm:g}: not even one joint fits",
                              settings=("constraints.min_link_mm",))
    searched = spec.model_copy(update={"constraints": spec.constraints.model_copy(update={"max_joints": most})})
    return pipeline.search_study(study.with_settings(searched))


def _finish_case(study: Study, result: ModeResult, case: dict, shared: dict) -> dict:
    spec = problem_from_dict(case["raw"])
    mine = study.with_settings(spec)
    r = mode_of(spec.search.mode).restrict(result, mine, shared)
    design = pipeline.dimension(mine, r)
    catalogs = shared.setdefault("catalogs", {})
    if spec.hardware.catalog not in catalogs:
        catalogs[spec.hardware.catalog] = pipeline.study_catalog(spec)
    record, robot, sizing = pipeline.finish(mine, r, design, catalogs[spec.hardware.catalog], allow_shortfall=True)
    return {"id": case["id"], "params": case["params"], "status": "ok", "reason": "",
            "row": _row(record, robot, sizing), "version": __version__}


def _failure(case: dict, exc: BaseException, seconds: float, unexpected: bool = False,
             names: dict[str, str] | None = None) -> dict:
    """A failed case's record; its reason names the settings as ``names`` says (see :attr:`SweepOptions.names`)."""
    status = "infeasible" if isinstance(exc, InfeasibleError) else "failed"
    reason = one_line(exc.shown(names or {}) if isinstance(exc, SpineDesignError) else exc)
    if unexpected:
        reason = f"{type(exc).__name__}: {reason}"
    return {"id": case["id"], "params": case["params"], "status": status, "reason": reason, "row": {},
            "version": __version__, "seconds": {"unit_search": round(seconds, 3), "case": 0.0}}


def _row(record: dict, robot: Robot, sizing: Sizing) -> dict:
    lines = bom_lines(robot, sizing)
    hw = sizing.hardware
    row = {"joints": "+".join(record["joints"]), "n_joints": record["n_joints"], "rms_mm": record["rms_mm"],
           "max_mm": record["max_mm"], "buildable": bool(sizing.ok),
           "shortfall": sizing.shortfalls[0] if sizing.shortfalls else "",
           "active_constraints": ";".join(record.get("active_constraints", [])),
           "link_lengths_mm": json.dumps(record["link_lengths_mm"]),
           "mass_kg": round(float(lines["total_mass_kg"].sum()), 4),
           "payload_kg": round(payload_kg(robot, hw), 4),
           "cost_eur": round(float(lines["total_cost_eur"].sum()), 2)}
    for n, best in sorted(record["best"].items(), key=lambda kv: int(kv[0])):
        row[f"rms_mm_at_{n}"] = best["rms_mm"]
        row[f"joints_at_{n}"] = best["joints"]
    return row


# --------------------------------------------------------------------------- #
# Executors
# --------------------------------------------------------------------------- #
def _payload(unit: Unit, todo: list[Case], names: dict[str, str]) -> dict:
    # The unit's cases read the same data (their catalogues may differ; each is read by its case).
    return {"key": unit.key, "raw": unit.raw, "names": names, "inputs": unit.cases[0].inputs,
            "cases": [{"id": c.id, "params": c.params, "raw": c.raw} for c in todo]}


def _worker_init(threads: int, parent: int) -> None:
    """Share the cores among the workers: each search's compiled kernels run
    on ``threads`` threads (the per-frame solves are independent, so the
    results do not depend on it)."""
    import signal

    import numba

    # Ctrl-C reaches the whole process group; the parent stops the workers.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent(parent)
    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))


def _die_with_parent(parent: int) -> None:
    """End this worker when the sweep that started it is killed (kill -9
    leaves it no chance to stop its workers): PR_SET_PDEATHSIG on Linux, and
    a watch on the parent's id everywhere."""
    import ctypes
    import signal
    import threading

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    if os.getppid() != parent:
        os._exit(1)
    threading.Thread(target=watch, daemon=True, name="spinedesign-parent-watch").start()


def _local(payloads: list[dict], workers: int) -> Iterator[list[dict]]:
    import multiprocessing

    workers = min(workers, len(payloads))
    if workers == 1:  # no pool to start: the units run here, one after another
        for p in payloads:
            yield run_unit(p)
        return
    # spawn: numba's and CasADi's threads do not survive a fork safely
    ctx = multiprocessing.get_context("spawn")
    threads = max(1, (os.cpu_count() or 1) // workers)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                               initargs=(threads, os.getpid()))
    try:
        # The workers start while Ctrl-C is ignored, and so inherit that:
        # a Ctrl-C during their imports must not print their tracebacks.
        with interrupt.ignored():
            futures = [pool.submit(run_unit, p) for p in payloads]
        for f in as_completed(futures):
            yield f.result()
    except BaseException:  # an interrupt: stop the workers now, not after their searches
        for process in list((getattr(pool, "_processes", None) or {}).values()):
            process.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()


def _dask(payloads: list[dict], workers: int, address: str | None) -> Iterator[list[dict]]:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise ProblemError("sweep.executor dask needs dask.distributed (pip install 'dask[distributed]')",
                           settings=("sweep.executor",)) from None
    cluster = None
    try:
        if address:
            client = Client(address, timeout="10s")
        else:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                                   host="127.0.0.1")
            client = Client(cluster)
    except OSError as exc:
        raise ProblemError(f"sweep.scheduler {address}: cannot connect ({exc})", settings=("sweep.scheduler",)) from None
    try:
        futures = [client.submit(run_unit, p, pure=False, key=f"spinedesign-unit-{p['key']}-{k}")
                   for k, p in enumerate(payloads)]
        for f in as_completed(futures):
            yield f.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# --------------------------------------------------------------------------- #
# The sweep
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class SweepOptions:
    """How to run a sweep."""

    executor: str = "local"  # local | dask
    workers: int = field(default_factory=lambda: os.cpu_count() or 1)
    scheduler: str | None = None  # tcp://HOST:PORT
    share: bool = True
    #: How the caller names settings (setting name -> its name for it; the
    #: command line: ``spinedesign.cli.FLAGS``) in the failed cases' stored
    #: reasons, as in the messages it prints; empty: the setting names.
    names: dict[str, str] = field(default_factory=dict, hash=False)


@dataclass(frozen=True)
class SweepOutcome:
    table: pd.DataFrame
    cases: tuple[Case, ...]
    units: int
    reused: int
    computed: int
    failed: int
    elapsed_s: float
    written: tuple[Path, ...]
    warnings: tuple[str, ...] = ()


# --------------------------------------------------------------------------- #
# Stored case records
# --------------------------------------------------------------------------- #
#: Largest case record read (bytes); one is about 1 KiB.
MAX_RECORD_BYTES = 4 * 1024 ** 2

_NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
_Text = Annotated[str, Field(max_length=20_000)]
_Name = Annotated[str, Field(max_length=2_000)]
_Param = bool | int | float | str | None | Annotated[list[int | float], Field(max_length=24)]
_AT = re.compile(r"(rms_mm|joints)_at_([1-9][0-9]?)")


class _Stored(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid")


class _Row(_Stored):
    """An ok case's results, as :func:`_row` makes them (lengths mm, masses kg, costs EUR)."""

    model_config = ConfigDict(extra="allow")
    joints: _Name
    n_joints: int = Field(ge=1, le=24)
    rms_mm: _NonNegative
    max_mm: _NonNegative
    buildable: bool
    shortfall: _Text
    active_constraints: _Text
    link_lengths_mm: _Name
    mass_kg: _NonNegative
    payload_kg: _NonNegative
    cost_eur: _NonNegative

    @field_validator("link_lengths_mm")
    @classmethod
    def _lengths(cls, v: str) -> str:
        try:
            lengths = json.loads(v)
        except (ValueError, RecursionError):
            lengths = None
        if not isinstance(lengths, list) or not all(
                isinstance(x, (int, float)) and math.isfinite(x) and x >= 0 for x in lengths):
            raise ValueError("is not a list of lengths")
        return v

    @model_validator(mode="after")
    def _per_count(self) -> "_Row":
        """The best result at each joint count: ``rms_mm_at_N`` (mm) and ``joints_at_N``."""
        for key, value in (self.model_extra or {}).items():
            match = _AT.fullmatch(key)
            if match is None:
                raise ValueError(f"{key} is not a result column")
            if match[1] == "joints":
                ok = isinstance(value, str) and len(value) <= 2_000
            else:
                ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
                if ok and value < 0:
                    raise ValueError(f"{key} is negative")
            if not ok:
                raise ValueError(f"{key} is not a {'joint list' if match[1] == 'joints' else 'finite number'}")
        return self


class _Seconds(_Stored):
    unit_search: _NonNegative
    case: _NonNegative


class _Record(_Stored):
    id: Annotated[str, Field(pattern=r"^[0-9a-f]{16}$")]
    params: Annotated[dict[str, _Param], Field(max_length=64)]
    reason: _Text
    version: _Name
    seconds: _Seconds
    warnings: Annotated[list[_Text], Field(max_length=1_000)]


class _OkRecord(_Record):
    """A case solved (see :func:`_finish_case`)."""

    status: Literal["ok"]
    row: _Row


class _FailedRecord(_Record):
    """A case that failed or was infeasible, with its reason (see :func:`_failure`)."""

    status: Literal["infeasible", "failed"]
    row: Annotated[dict[str, Any], Field(max_length=0)]


_RECORD = TypeAdapter(Annotated[_OkRecord | _FailedRecord, Field(discriminator="status")])


def _what_is_wrong(exc: ValidationError) -> str:
    """The first problem of a stored record, in a few words."""
    err = exc.errors(include_url=False)[0]
    kind, msg = err["type"], err["msg"]
    names = [str(p) for p in err["loc"] if isinstance(p, str) and p not in ("ok", "infeasible", "failed")]
    field_ = names[-1] if names else ""
    if kind == "json_invalid":
        if "recursion limit" in msg:
            return "nested too deeply"
        if "unicode" in msg or "utf-8" in msg.lower():
            return "not UTF-8 text"
        return f"not JSON ({msg.removeprefix('Invalid JSON: ')})"
    if kind in ("model_type", "model_attributes_type", "dict_type") and not field_:
        return "not a JSON object"
    if kind == "union_tag_not_found":
        return "status is missing"
    if kind == "union_tag_invalid":
        return "status is not ok, infeasible or failed"
    described = {"missing": "is missing", "greater_than_equal": "is negative", "finite_number": "is not finite",
                 "extra_forbidden": "is not a record key", "too_long": "is too long",
                 "string_pattern_mismatch": "is not a case id"}
    if kind in described:
        return f"{field_} {described[kind]}".strip()
    if kind == "value_error":
        text = msg.removeprefix("Value error, ")
        return text if text.split(" ", 1)[0].startswith(("rms_mm_at_", "joints_at_")) or not field_ \
            else f"{field_} {text}"
    return f"{field_ or 'record'}: {msg[:1].lower()}{msg[1:]}"


def _record_problem(path: Path, case_id: str) -> tuple[dict | None, str | None]:
    """The stored record of ``case_id`` at ``path`` and None, or None and
    what is wrong with it (None again when there is no record)."""
    if not path.exists():
        return None, None
    if not path.is_file():  # a FIFO would block
        return None, "not a regular file"
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_RECORD_BYTES + 1)
    except OSError as exc:
        return None, f"unreadable: {exc.strerror or exc}"
    if len(data) > MAX_RECORD_BYTES:
        return None, f"larger than {MAX_RECORD_BYTES // 1024 ** 2} MiB"
    try:
        record = _RECORD.validate_json(data)
    except ValidationError as exc:
        return None, _what_is_wrong(exc)
    if record.id != case_id:
        return None, f"its id {record.id} is not its file's"
    return json.loads(data), None  # as stored (the table of a resumed sweep is the same as of a whole one)


def _load_record(path: Path, case_id: str) -> dict | None:
    """The stored record of ``case_id`` at ``path``, or None to compute the
    case (again): missing, or invalid, with one warning naming the file."""
    record, problem = _record_problem(path, case_id)
    if problem is not None:
        log.warning("sweep: %s/%s: invalid record (%s); recomputed", path.parent.name, path.name, problem)
    return record


def run_sweep(cases: list[Case], out: Path, options: SweepOptions = SweepOptions(),
              progress: Callable[[int, int], None] | None = None, force: bool = False) -> SweepOutcome:
    """Run every case not stored yet in ``out/cases`` and write the table and plots."""
    t0 = time.perf_counter()
    out = Path(out)
    store = out / "cases"
    # The sweep's own files are replaced on every run (it resumes); a user's
    # file of their name is not. Opened first: an unwritable folder is
    # answered before any case runs.
    with OutputSet(out, SWEEP_FILES, force=True) as outputs:
        store.mkdir(parents=True, exist_ok=True)
        for stale in store.glob(".*.tmp-*"):  # left by a sweep killed while writing
            stale.unlink()
        if force:
            for old in store.glob("*.json"):
                old.unlink()
        records = {c.id: r for c in cases if (r := _load_record(store / f"{c.id}.json", c.id)) is not None}
        reused = len(records)
        units = plan_units(cases, options.share)
        try:
            _run_cases(cases, units, records, store, options, progress)
        except interrupt.Interrupted as exc:
            exc.outcome = f"{len(records)} of {len(cases)} cases kept in {store}/; run again to resume"
            raise
        table = sweep_table(cases, records)
        render_sweep_outputs(outputs.scratch, cases, table, units, reused, time.perf_counter() - t0)
        written = outputs.commit()
    failed = int((table["status"] != "ok").sum())
    warnings = tuple(dict.fromkeys(w for c in cases for w in records[c.id].get("warnings", [])))
    return SweepOutcome(table, tuple(cases), len(units), reused, len(cases) - reused, failed,
                        time.perf_counter() - t0, tuple(written), warnings)


def _run_cases(cases: list[Case], units: list[Unit], records: dict[str, dict], store: Path,
               options: SweepOptions, progress: Callable[[int, int], None] | None) -> None:
    """Run the cases not in ``records``; each finished case is stored at once
    (one atomic file), so an interrupted sweep keeps it."""
    payloads = []
    for unit in units:
        todo = [c for c in unit.cases if c.id not in records]
        if todo:
            payloads.append(_payload(unit, todo, dict(options.names)))
    done = len(records)
    if progress:
        progress(done, len(cases))
    if not payloads:
        return
    if options.executor == "dask" or options.scheduler:
        stream = _dask(payloads, options.workers, options.scheduler)
    elif options.executor == "local":
        stream = _local(payloads, max(1, options.workers))
    else:
        raise ProblemError(f"sweep.executor {options.executor!r}: expected local or dask", settings=("sweep.executor",))
    try:
        for batch in stream:
            with interrupt.deferred():  # a case record is stored whole, with its count
                for record in batch:
                    atomic_write_text(store / f"{record['id']}.json", json.dumps(record, indent=1) + "\n")
                    records[record["id"]] = record
                    done += 1
            if progress:
                progress(done, len(cases))
    finally:
        stream.close()


def _param_columns(cases: list[Case]) -> dict[str, str]:
    keys = list(dict.fromkeys(k for c in cases for k in c.params))
    names = {}
    for k in keys:
        name = "subject" if k == "subject" else k.rsplit(".", 1)[-1]
        names[k] = k.replace(".", "_") if name in names.values() else name
    return names


def sweep_table(cases: list[Case], records: dict[str, dict]) -> pd.DataFrame:
    """One row per case, in plan order: its parameters, status and results."""
    names = _param_columns(cases)
    rows = []
    for c in cases:
        r = records[c.id]
        row: dict[str, Any] = {"case": c.id}
        for k, v in c.params.items():
            if k == "constraints.joint_range_deg":
                row["joint_lo_deg"], row["joint_hi_deg"] = float(v[0]), float(v[1])
            else:
                row[names[k]] = v
        row["mode"] = c.raw["search"]["mode"]
        row["status"], row["reason"] = r["status"], r["reason"]
        row.update(r["row"])
        rows.append(row)
    table = pd.DataFrame(rows)
    for column, dtype in (("n_joints", "Int64"), ("max_joints", "Int64"), ("buildable", "boolean")):
        if column in table:
            table[column] = table[column].astype(dtype)
    ordered = [c for c in table.columns if not c.startswith(("rms_mm_at_", "joints_at_"))]
    at = sorted((c for c in table.columns if c.startswith(("rms_mm_at_", "joints_at_"))),
                key=lambda c: (int(c.rsplit("_", 1)[-1]), c.startswith("joints")))
    return table[ordered + at]


#: The sweep's files beside its cases/ folder.
SWEEP_FILES = ("sweep.csv", "sweep.parquet", "sweep.json", "error_vs_joints.png", "pareto.png", "heatmap.png")


def render_sweep_outputs(folder: Path, cases: list[Case], table: pd.DataFrame, units: list[Unit], reused: int,
                         elapsed_s: float) -> None:
    """sweep.csv (and sweep.parquet with pyarrow), sweep.json and the plots, into ``folder``."""

    (folder / "sweep.csv").write_text(csv_frame(table).to_csv(index=False), encoding="utf-8")  # names as inert text
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        pass
    else:
        table.to_parquet(folder / "sweep.parquet", index=False)
    axes = list(dict.fromkeys(k for c in cases for k in c.params))
    sweep_plots.write_plots(folder, table, axes)
    summary = {"spinedesign": __version__, "cases": len(cases), "units": len(units),
               "reused": reused, "computed": len(cases) - reused,
               "status": {k: int(v) for k, v in table["status"].value_counts().items()},
               "axes": axes, "case_ids": [c.id for c in cases], "elapsed_s": round(elapsed_s, 3),
               "shared_work": "cases differing only in max_joints, tolerance, hardware (and, in paper mode, "
                              "min_link) share one search"}
    (folder / "sweep.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
