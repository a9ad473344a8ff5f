"""Problem files: the study as written (TOML), validated; every default stated here.

A problem file (TOML) describes the trials, the spine markers, how to find
the sagittal plane, the reference posture and the constraints; see the README
for every key. :func:`~spinedesign.study.study.load_study` turns it into a :class:`Study`: every trial
read, in metres, projected to the sagittal plane and checked (see
:mod:`spinedesign.study.study`).
"""

from __future__ import annotations

import logging
import re
import sys
from pathlib import Path
from collections.abc import Mapping
from typing import Any, Literal

from pydantic import (BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator,
                      model_validator)

from spinedesign.errors import ProblemError
from spinedesign.recordings.readers import RATE_RANGE_HZ, check_units
from spinedesign.files.names import unshowable
from spinedesign.files.reading import read_bounded

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

log = logging.getLogger(__name__)

#: Largest problem file read, bytes: a problem lists trials, a few lines each.
MAX_PROBLEM_BYTES = 4 * 1024 ** 2


class _Strict(BaseModel):
    # allow_inf_nan=False: no key takes inf or nan (TOML writes them as inf, nan).
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


# Upper bounds of the numeric keys. Each is far beyond any spine or prototype
# yet keeps every derived number (frames, forces, speeds) finite and printable.
#: Masses carried by the spine, kg.
MAX_MASS_KG = 100.0
#: The smoothness weight: fits saturate by 1e4 (the motion is frozen) and the
#: solver still converges at 1e15 on the planted chain, but not at 1e20.
MAX_SMOOTH = 1e6
#: Joint-centre depth, mm: 500 mm converges on the bundled study; fits
#: degrade from 5 m (the start is half the depth in).
MAX_DEPTH_MM = 500.0


class TrialSpec(_Strict):
    """One recording of the study."""

    file: str
    subject: str = "S1"
    motion: str | None = None
    name: str | None = None
    format: Literal["c3d", "trc", "motive", "bvh", "csv"] | None = None
    units: str | float | None = None  # mm, cm, m, in, ft, or metres per file unit (io.UNIT_RANGE_M)
    rate_hz: float | None = Field(default=None, ge=RATE_RANGE_HZ[0], le=RATE_RANGE_HZ[1])

    @field_validator("units", mode="before")
    @classmethod
    def _known_unit(cls, v: object) -> object:
        check_units(v)
        return v

    @field_validator("subject", "motion", "name")
    @classmethod
    def _showable(cls, v: str | None, info: ValidationInfo) -> str | None:
        """Names printed in summaries and written into files: see :func:`.names.unshowable`."""
        what = "trial name" if info.field_name == "name" else str(info.field_name)
        return v if v is None else _showable_name(v, what)

    @model_validator(mode="after")
    def _showable_stem(self) -> "TrialSpec":
        """A trial without a name is named after its file: that name too must be showable."""
        if self.name is None:
            _showable_name(Path(self.file).stem, "trial name (the file's name; give the trial a name)")
        return self


class PlaneSpec(_Strict):
    """How each trial is projected: up and forward ("auto" or a lab axis),
    one plane per subject, trial or study ("auto": per subject when its
    trials share a placement in the lab, else per trial), and whether the
    base is fixed in the lab or follows the bottom marker ("auto": follows
    when the bottom marker travels more than 30 mm)."""

    up: str = "auto"
    forward: str = "auto"
    per: Literal["auto", "subject", "trial", "study"] = "auto"
    base: Literal["auto", "fixed", "follow"] = "auto"
    planarity_warn_mm: float = Field(default=15.0, gt=0, le=1000)


class ReferenceSpec(_Strict):
    kind: Literal["mean", "rest", "static"] = "rest"
    rest_seconds: float = Field(default=0.5, gt=0, le=60)
    static_file: str | None = None

    @model_validator(mode="after")
    def _static_needs_file(self) -> "ReferenceSpec":
        if self.kind == "static" and not self.static_file:
            raise ValueError("kind = 'static' needs static_file")
        return self


#: The most joints a spine may have (problem files, design.json).
MAX_JOINTS = 24


class ConstraintSpec(_Strict):
    max_joints: int = Field(default=4, ge=1, le=MAX_JOINTS)
    min_link_mm: float = Field(default=100.0, ge=0, le=1000)
    joint_range_deg: tuple[float, float] = (-3.0, 17.0)
    max_depth_mm: float = Field(default=80.0, ge=0, le=MAX_DEPTH_MM)
    max_speed_deg_s: float | None = Field(default=None, gt=0, le=36000)  # 100 turns a second
    # 3D spines (search.axes): each joint's lateral bend (right positive) and
    # axial twist (left positive) range. Lateral: a human's thoracolumbar
    # lateral bend, about +-25-30 deg from T1 to S1 (White & Panjabi), shared
    # by the 2-4 joints of a robot spine, and the flexion cylinder's 20 deg
    # span, split evenly, for the second cylinder of a universal joint.
    # Twist: trunk axial rotation, about +-35-40 deg mostly thoracic, over a
    # few joints; a rack-and-pinion rotary actuator turns 90-180 deg, so the
    # human's range, not the part's, limits it.
    lateral_range_deg: tuple[float, float] = (-10.0, 10.0)
    twist_range_deg: tuple[float, float] = (-15.0, 15.0)

    @field_validator("joint_range_deg", "lateral_range_deg", "twist_range_deg")
    @classmethod
    def _ordered(cls, v: tuple[float, float]) -> tuple[float, float]:
        lo, hi = v
        if not (-180.0 <= lo < hi <= 180.0):
            raise ValueError(f"expected LO < HI within -180..180 degrees, got {lo}, {hi}")
        if lo > 0 or hi < 0:
            raise ValueError(f"the range {lo}..{hi} must contain 0, the reference posture")
        return v


class SearchSpec(_Strict):
    mode: Literal["design", "paper"] = "design"
    tolerance_pct: float = Field(default=10.0, ge=0, le=1000)
    objective: Literal["sum", "worst_trial"] = "sum"
    smooth: float = Field(default=0.0, ge=0, le=MAX_SMOOTH)
    shape_weight: float = Field(default=0.01, gt=0, le=MAX_SMOOTH)
    joints: str | None = None
    verify: bool = False
    per_subject: bool = False
    time_limit_s: float | None = Field(default=None, gt=0, le=1e7)
    #: The axes offered at every joint; the search decides which each joint
    #: keeps. Flexion alone is the planar (sagittal) spine.
    axes: tuple[Literal["flexion", "lateral", "twist"], ...] = ("flexion",)

    @field_validator("axes")
    @classmethod
    def _some_axes(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        if not v:
            raise ValueError("offers no axis; give one or more of flexion, lateral, twist")
        if len(set(v)) != len(v):
            raise ValueError(f"names an axis twice: {', '.join(v)}")
        return tuple(a for a in ("flexion", "lateral", "twist") if a in v)

    @property
    def spatial(self) -> bool:
        """Whether the spine is 3D (any axis besides flexion)."""
        return self.axes != ("flexion",)

    @field_validator("joints")
    @classmethod
    def _named(cls, v: str | None) -> str | None:
        if v is not None and not v.strip():
            raise ValueError("names no joint; give the top marker below each joint, e.g. SACR+T12, "
                             "or leave it out to search")
        return v


class HardwareSpec(_Strict):
    """The prototype's hardware settings (Sec. IV): supply pressure, safety
    factor, payload carried by the spine, how much of each link the joint
    modules take, and the low-pass cut-off of the joint speeds the actuators
    are sized for. Masses in kg, lengths in mm, frequencies in Hz.

    ``speed_cutoff_hz`` is the cut-off of the zero-lag Butterworth filter
    applied to each trial's fitted angles before they are differentiated
    (see :func:`spinedesign.robot.description.joint_speed`); a cut-off at or above a
    trial's Nyquist frequency leaves that trial unfiltered."""

    pressure_mpa: float = Field(default=0.5, gt=0, le=10)
    safety_factor: float = Field(default=2.0, ge=1, le=100)
    head_kg: float = Field(default=1.0, ge=0, le=MAX_MASS_KG)
    head_offset_mm: float = Field(default=120.0, ge=0, le=2000)
    arms_kg: float = Field(default=1.0, ge=0, le=MAX_MASS_KG)
    skin_kg_per_m: float = Field(default=0.5, ge=0, le=MAX_MASS_KG)
    module_allowance_mm: float = Field(default=20.0, ge=0, le=1000)
    speed_cutoff_hz: float = Field(default=6.0, gt=0, le=1000)
    catalog: str | None = None


class ProblemSpec(_Strict):
    """A study as written in a problem file (lengths in mm, angles in degrees)."""

    name: str = "study"
    markers: list[str] | str
    trials: list[TrialSpec] = Field(min_length=1)
    plane: PlaneSpec = PlaneSpec()
    reference: ReferenceSpec = ReferenceSpec()
    constraints: ConstraintSpec = ConstraintSpec()
    search: SearchSpec = SearchSpec()
    hardware: HardwareSpec = HardwareSpec()
    sweep: dict[str, Any] = Field(default_factory=dict)  # spinedesign sweep: dotted key -> values
    #: 3D spines: off-midline markers riding on a link, by the link:
    #: "base", "top", or a spine marker (the link that carries it) ->
    #: recorded marker names, e.g. {"base": ["LPSI", "RPSI"]}.
    attach: dict[str, list[str]] = Field(default_factory=dict)
    base_dir: str = "."

    @field_validator("name")
    @classmethod
    def _label(cls, v: str) -> str:
        """The study's label, shown in one-line messages and titles (its
        output folder is its :func:`.names.file_stem`): one line, not blank."""
        if not v.strip():
            raise ValueError("the study needs a name that is not blank")
        return _showable_name(v, "study name")

    def record(self) -> dict:
        """The problem as design.json records it: every key, except the 3D
        ones (:data:`SPATIAL_KEYS`) while they keep their defaults, so a
        planar study's record is what it was before 3D spines existed."""
        raw = self.model_dump(mode="json")
        defaults = {"constraints": ConstraintSpec(), "search": SearchSpec()}
        for section, key in SPATIAL_KEYS:
            if section is None:
                if not getattr(self, key):
                    raw.pop(key)
            elif getattr(getattr(self, section), key) == getattr(defaults[section], key):
                raw[section].pop(key)
        return raw

    def resolve(self, path: str) -> Path:
        p = Path(path).expanduser()
        return p if p.is_absolute() else Path(self.base_dir) / p


def _showable_name(name: str, what: str) -> str:
    """``name`` if it can be printed and written (:func:`.names.unshowable`), else ValueError."""
    fault = unshowable(name, what)
    if fault is not None:
        raise ValueError(fault)
    return name


#: The keys 3D spines added: (section or None, key).
SPATIAL_KEYS: tuple[tuple[str | None, str], ...] = (
    ("constraints", "lateral_range_deg"), ("constraints", "twist_range_deg"), ("search", "axes"), (None, "attach"))


def parse_joint_range(text: str, option: str = "constraints.joint_range_deg",
                      whole: str | None = None) -> tuple[float, float]:
    """A joint range typed as ``LO,HI`` (degrees, as typed; checked as a
    setting by :class:`ConstraintSpec`). ``whole``: the text the range is
    part of, for the message (a sweep's ``LO,HI;LO,HI``)."""
    try:
        lo, hi = (float(p) for p in str(text).replace(" ", "").split(","))
    except ValueError:
        raise ProblemError(f"{option} {whole if whole is not None else text!r}: expected LO,HI in degrees, "
                           "e.g. constraints.joint_range_deg=-3,17"
                           + (" (several separated by ;)" if whole is not None else ""),
                           settings=(option, "constraints.joint_range_deg")) from None
    return lo, hi


def read_problem(path: str | Path) -> ProblemSpec:
    """Read and validate a problem file; relative paths in it are relative to
    the file. Raises ProblemError with one line naming the file and the key."""
    p = Path(path)
    data = read_bounded(p, "problem file", MAX_PROBLEM_BYTES, ProblemError)  # a regular file, never a FIFO
    try:
        raw = tomllib.loads(data.decode("utf-8").replace("\r\n", "\n").replace("\r", "\n"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ProblemError(f"{p}: not valid TOML ({exc})") from None
    raw.setdefault("base_dir", str(p.resolve().parent))
    raw.setdefault("name", p.stem)
    return problem_from_dict(raw, where=str(p))


def problem_from_dict(raw: dict, where: str = "problem", flags: Mapping[str, str] | None = None) -> ProblemSpec:
    """Validate a problem given as a dict (as from TOML).

    A bad value gives one line: ``"<where>: <key>: <what is wrong>"``, or,
    when ``flags`` says the key was set on the command line (dotted key ->
    the option as typed, e.g. ``{"constraints.max_depth_mm": "--max-depth
    inf"}``; ``trials.*.units`` stands for every trial's units),
    ``"<option>: <what is wrong> (<key>)"``.
    """
    try:
        return ProblemSpec.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(x) for x in err["loc"]) or "(top level)"
        msg = _plain(err["msg"])
        flag = _flag_of(loc, flags or {})
        if flag is not None:
            raise ProblemError(f"{flag}: {msg} ({loc})") from None
        raise ProblemError(f"{where}: {loc}: {msg}") from None


#: pydantic's wording, as the messages say it.
_PLAIN = (("Value error, ", ""), ("Input should be less than or equal to", "must be at most"),
          ("Input should be greater than or equal to", "must be at least"),
          ("Input should be greater than", "must be more than"), ("Input should be less than", "must be less than"),
          ("Input should be a finite number", "must be a finite number"), ("Input should be", "must be"))


def _plain(msg: str) -> str:
    for old, new in _PLAIN:
        msg = msg.replace(old, new)
    return msg


def _flag_of(loc: str, flags: Mapping[str, str]) -> str | None:
    """The command-line option that set the key at ``loc`` (or the key holding it), if any."""
    key = re.sub(r"(?<=^trials\.)\d+(?=\.)", "*", loc)
    holders = [dotted for dotted in flags if key == dotted or key.startswith(dotted + ".")]
    return flags[max(holders, key=len)] if holders else None
