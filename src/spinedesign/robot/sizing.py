"""The prototype's hardware: parts catalogue, mass model, gravity torques,
actuator sizing and the bill of materials (paper Sec. IV).

The mechanism. Each joint is a module (axle, two bearings, two mounting
brackets) between two T-slot extrusion links. One double-acting pneumatic
cylinder per joint is mounted on the lower link, its rod perpendicular to the
structure on a linear guide, with a linear damper in parallel; the rod works
on a lever of arm ``r`` fixed to the upper link. The rod then moves
``x = r tan(q)`` for a joint angle ``q`` (a Scotch-yoke), so

* the stroke a joint needs is ``r (tan q_max - tan q_min)`` over its fitted range;
* a rod force ``F`` gives a joint torque ``F r / cos^2 q``;
* a damper of coefficient ``c`` resists with ``c r^2 qdot / cos^4 q``.

The cylinder is mounted so that its advancing (full-bore) side drives the
direction that needs the larger force; the retracting (annulus) side drives
the other. A joint is sized when its stroke covers the fitted range, its
force in each direction covers the peak quasi-static demand (gravity and
damper) times the safety factor, and its piston speed covers the fitted peak
speed. A joint that no catalogue choice satisfies is reported with its
shortfall; nothing is silently passed. Joint speeds (piston speed, damper
torque) come from :func:`~spinedesign.robot.description.joint_speed`: each trial's fitted
angles low-pass filtered at ``hardware.speed_cutoff_hz``, then differentiated.

The mass model. Extrusion mass per metre times each link's cut length (link
length minus one module allowance per joint end) and the skin mass per metre
of link sit at the link's midpoint; each joint's module and actuator set sit
on its axis; the head sits ``head_offset_mm`` beyond the top marker along the
top link and the arms at the top marker; valves sit on the base manifold.
Gravity points down (-y); torques are about each joint axis, flexion positive.

The catalogue also lists universal joints (kind ``ujoint``) and rotary
actuators (kind ``rotary``) for the 3D sizing of
:mod:`spinedesign.robot.spatial_sizing`; the planar sizing never picks them,
and a catalogue may leave them (and their columns) out.

SI units inside: metres, kilograms, newtons, seconds, radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from io import BytesIO
from pathlib import Path

import numpy as np
import pandas as pd

from spinedesign.errors import DataError
from spinedesign.files.reading import excerpt, read_bounded
from spinedesign.study.problem import HardwareSpec
from spinedesign.robot.description import Robot, joint_speed

G = 9.80665  # m/s^2

#: Beyond this angle a lever on a slider (x = r tan q) cannot drive a joint.
MAX_LEVER_ANGLE_RAD = np.deg2rad(80.0)

#: Every catalogue column and what it means (units in the names).
CATALOG_COLUMNS: dict[str, str] = {
    "kind": "extrusion, axle, bearing, bracket, fitting, valve, fastener, lever, cylinder, guide, damper, "
            "ujoint or rotary (the last two for 3D spines only)",
    "part": "part number (unique)",
    "description": "free text",
    "unit_mass_kg": "mass of one part, kg (all kinds but extrusion)",
    "unit_cost_eur": "price of one part, EUR (all kinds but extrusion)",
    "qty_per_joint": "how many each joint takes (axle, bearing, bracket, fitting, valve, fastener)",
    "mass_per_m_kg": "extrusion mass per metre, kg/m",
    "cost_per_m_eur": "extrusion price per metre, EUR/m",
    "bore_mm": "cylinder bore, mm",
    "rod_mm": "cylinder rod diameter, mm",
    "stroke_mm": "cylinder standard stroke, mm (one row per stroke)",
    "max_speed_mm_s": "cylinder's highest rated piston speed, mm/s",
    "max_pressure_mpa": "cylinder's or rotary actuator's rated (highest) pressure, MPa",
    "lever_arm_mm": "lever arm from the joint axis to the rod's line, mm",
    "travel_mm": "guide or damper travel, mm",
    "damping_n_s_per_m": "damper coefficient, N s/m",
    "rated_torque_n_m": "ujoint: rated torque through the joint, N m; rotary: output torque at rated_pressure_mpa, N m",
    "rated_pressure_mpa": "rotary: the pressure its rated_torque_n_m is given at, MPa (torque scales with pressure)",
    "angle_deg": "rotary: rotation range, deg; ujoint: largest angle between its two shafts, deg",
}

#: Columns only the 3D kinds use: a catalogue without them reads as if they were empty.
_OPTIONAL_COLUMNS = ("rated_torque_n_m", "rated_pressure_mpa", "angle_deg")

#: Largest catalogue file read, bytes (the shipped one is 6 KiB).
MAX_CATALOG_BYTES = 16 * 1024 ** 2

#: Largest value of each numeric column (the smallest is 0): far beyond any
#: part of a pneumatic spine, yet every force, mass, cost and speed derived
#: from them stays finite and printable.
CATALOG_LIMITS: dict[str, float] = {
    "unit_mass_kg": 100.0, "unit_cost_eur": 1e6, "qty_per_joint": 1000, "mass_per_m_kg": 100.0,
    "cost_per_m_eur": 1e6, "bore_mm": 1000.0, "rod_mm": 1000.0, "stroke_mm": 5000.0, "max_speed_mm_s": 1e5,
    "max_pressure_mpa": 100.0, "lever_arm_mm": 1000.0, "travel_mm": 5000.0, "damping_n_s_per_m": 1e7,
    "rated_torque_n_m": 1e5, "rated_pressure_mpa": 100.0, "angle_deg": 3600.0,
}

#: Columns that each kind must fill (besides kind, part, description).
_NEEDS: dict[str, tuple[str, ...]] = {
    "extrusion": ("mass_per_m_kg", "cost_per_m_eur"),
    "axle": ("unit_mass_kg", "unit_cost_eur", "qty_per_joint"),
    "bearing": ("unit_mass_kg", "unit_cost_eur", "qty_per_joint"),
    "bracket": ("unit_mass_kg", "unit_cost_eur", "qty_per_joint"),
    "fitting": ("unit_mass_kg", "unit_cost_eur", "qty_per_joint"),
    "valve": ("unit_mass_kg", "unit_cost_eur", "qty_per_joint"),
    "fastener": ("unit_mass_kg", "unit_cost_eur", "qty_per_joint"),
    "lever": ("unit_mass_kg", "unit_cost_eur", "lever_arm_mm"),
    "cylinder": ("unit_mass_kg", "unit_cost_eur", "bore_mm", "rod_mm", "stroke_mm", "max_speed_mm_s",
                 "max_pressure_mpa"),
    "guide": ("unit_mass_kg", "unit_cost_eur", "travel_mm"),
    "damper": ("unit_mass_kg", "unit_cost_eur", "travel_mm", "damping_n_s_per_m"),
    "ujoint": ("unit_mass_kg", "unit_cost_eur", "rated_torque_n_m", "angle_deg"),
    "rotary": ("unit_mass_kg", "unit_cost_eur", "rated_torque_n_m", "rated_pressure_mpa", "max_pressure_mpa",
               "angle_deg"),
}
#: Kinds only a 3D spine needs: a catalogue may have none of them.
_OPTIONAL_KINDS = ("ujoint", "rotary")
_MODULE_KINDS = ("axle", "bearing", "bracket")
_PER_JOINT_KINDS = ("fitting", "valve", "fastener")


def default_catalog_path() -> Path:
    """The catalogue shipped with the package."""
    return Path(str(resources.files("spinedesign") / "data" / "catalog.csv"))


@dataclass(frozen=True)
class Catalog:
    """A checked parts catalogue: one table, rows by kind. Lookups are
    memoised: a sweep sizes many designs from one catalogue."""

    path: Path
    table: pd.DataFrame
    _memo: dict = field(default_factory=dict, compare=False, repr=False)

    def _cached(self, key: tuple, make):
        if key not in self._memo:
            self._memo[key] = make()
        return self._memo[key]

    def of(self, kind: str) -> pd.DataFrame:
        return self._cached(("of", kind), lambda: self.table[self.table["kind"] == kind])

    def rows(self, kind: str, order: tuple[str, ...]) -> list[pd.Series]:
        """The parts of a kind as rows, sorted by ``order``."""
        return self._cached(("rows", kind, order),
                            lambda: [r for _, r in self.of(kind).sort_values(list(order)).iterrows()])

    def smallest(self, kind: str, column: str, at_least: float) -> pd.Series | None:
        """The part of a kind with the smallest ``column`` >= ``at_least`` (then the cheapest)."""
        return self._cached(("smallest", kind, column, at_least), lambda: _smallest(self.of(kind), column, at_least))

    def per_joint_kg(self, kinds: tuple[str, ...]) -> float:
        """Mass of the parts of these kinds that every joint takes."""
        return self._cached(("kg", kinds), lambda: sum(float(r.unit_mass_kg * r.qty_per_joint) for k in kinds
                                                       for r in self.of(k).itertuples()))


def load_catalog(path: str | Path | None = None) -> Catalog:
    """Read and check a catalogue CSV (the shipped one when ``path`` is None).
    Lines starting with '#' are comments. Raises DataError naming the file,
    line and column of the first problem."""
    p = Path(path) if path is not None else default_catalog_path()
    data = read_bounded(p, "catalogue file", MAX_CATALOG_BYTES)  # a regular file, never a FIFO
    try:
        table = pd.read_csv(BytesIO(data), comment="#", dtype={"kind": str, "part": str, "description": str})
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise DataError(f"{p}: not a readable CSV catalogue ({' '.join(str(exc).split())})") from None
    for c in _OPTIONAL_COLUMNS:
        if c not in table.columns:
            table[c] = np.nan
    missing = [c for c in CATALOG_COLUMNS if c not in table.columns]
    if missing:
        raise DataError(f"{p}: catalogue column {missing[0]!r} is missing (columns: {', '.join(CATALOG_COLUMNS)})")
    _check_rows(p, table)
    return Catalog(p, table.reset_index(drop=True))


def _check_rows(p: Path, table: pd.DataFrame) -> None:
    numeric = [c for c in CATALOG_COLUMNS if c not in ("kind", "part", "description")]
    for c in numeric:
        values = pd.to_numeric(table[c], errors="coerce")
        bad = values.isna() & table[c].notna()
        if bad.any():
            i = int(np.flatnonzero(bad.to_numpy())[0])
            raise DataError(f"{p} line {i + 2}, column {c}: {excerpt(table[c].iloc[i])} is not a number")
        given = values.to_numpy(dtype=float)
        with np.errstate(invalid="ignore"):
            wrong = ~np.isnan(given) & ~((given >= 0) & (given <= CATALOG_LIMITS[c]))  # inf is wrong too
        if wrong.any():
            i = int(np.flatnonzero(wrong)[0])
            raise DataError(f"{p} line {i + 2}, column {c}: {given[i]:g} is outside 0..{CATALOG_LIMITS[c]:g}")
        if c == "qty_per_joint" and (given[~np.isnan(given)] % 1).any():
            i = int(np.flatnonzero(~np.isnan(given) & (given % 1 != 0))[0])
            raise DataError(f"{p} line {i + 2}, column {c}: {given[i]:g} is not a whole number of parts")
        table[c] = values
    for i, r in table.iterrows():
        line = f"{p} line {int(i) + 2}"
        if r["kind"] not in _NEEDS:
            raise DataError(f"{line}, column kind: unknown kind {excerpt(r['kind'])} "
                            f"(expected {', '.join(_NEEDS)})")
        for c in _NEEDS[r["kind"]]:
            if not np.isfinite(r[c]) or r[c] < 0 or (r[c] == 0 and c not in ("unit_cost_eur", "unit_mass_kg")):
                raise DataError(f"{line}, column {c}: a {r['kind']} needs a positive {c}, got {r[c]!r}")
        if r["kind"] == "cylinder" and r["rod_mm"] >= r["bore_mm"]:
            raise DataError(f"{line}: cylinder {excerpt(r['part'])}: rod {r['rod_mm']:g} mm is not smaller than "
                            "the bore")
    dup = table["part"].duplicated()
    if dup.any():
        raise DataError(f"{p}: part {excerpt(table['part'][dup].iloc[0])} is listed twice")
    for kind in _NEEDS:
        if kind not in _OPTIONAL_KINDS and not (table["kind"] == kind).any():
            raise DataError(f"{p}: the catalogue has no {kind!r} part; every design needs one")


# --------------------------------------------------------------------------- #
# Mass model and gravity torque
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class PointMass:
    """A lumped mass riding on link ``link`` (0 = base) at ``point`` in the
    rest posture (robot frame, m)."""

    name: str
    kg: float
    link: int
    point: np.ndarray


def cut_lengths_m(robot: Robot, hw: HardwareSpec) -> np.ndarray:
    """Extrusion cut length of each link (base .. top): its length minus one
    module allowance per joint end; never negative."""
    allowance = hw.module_allowance_mm / 1000
    ends = np.array([1] + [2] * (robot.n_joints - 1) + [1], float)
    return np.maximum(robot.link_lengths_m - allowance * ends, 0.0)


def structure_masses(robot: Robot, catalog: Catalog, hw: HardwareSpec,
                     actuator_kg: np.ndarray) -> list[PointMass]:
    """Every mass the spine carries: links, skin, modules, actuator sets
    (``actuator_kg`` per joint), head and arms."""
    ext = catalog.of("extrusion").iloc[0]
    module_kg = catalog.per_joint_kg(_MODULE_KINDS)
    on_joint_kg = catalog.per_joint_kg(("fitting", "fastener"))
    cuts = cut_lengths_m(robot, hw)
    masses = []
    for a, (start, end, p0, p1) in enumerate(robot.link_ends):
        mid = (p0 + p1) / 2
        length = float(np.linalg.norm(p1 - p0))
        masses.append(PointMass(f"extrusion {start}-{end}", float(ext.mass_per_m_kg) * cuts[a], a, mid))
        masses.append(PointMass(f"skin {start}-{end}", hw.skin_kg_per_m * length, a, mid))
    for j in range(robot.n_joints):
        c = robot.centres[j]
        masses.append(PointMass(f"module J{j + 1}", module_kg + on_joint_kg, j, c))
        masses.append(PointMass(f"actuator set J{j + 1}", float(actuator_kg[j]), j, c))
    n = robot.n_joints
    top, last = robot.markers[-1], robot.centres[-1]
    direction = top - last
    norm = np.linalg.norm(direction)
    direction = direction / norm if norm > 1e-9 else np.array([0.0, 1.0])
    masses.append(PointMass("head", hw.head_kg, n, top + direction * hw.head_offset_mm / 1000))
    masses.append(PointMass("arms", hw.arms_kg, n, top.copy()))
    return [m for m in masses if m.kg > 0]


def payload_kg(robot: Robot, hw: HardwareSpec) -> float:
    """What the spine carries besides its own parts, kg: the head, the arms
    and the skin along every link (the point masses of
    :func:`structure_masses` that are not the structure)."""
    return hw.head_kg + hw.arms_kg + hw.skin_kg_per_m * float(robot.link_lengths_m.sum())


def _point_paths(robot: Robot, q: np.ndarray, masses: list[PointMass]) -> np.ndarray:
    """Where each mass is in each frame: (T, K, 2), m."""
    moved = robot.joint_positions(q)  # (T, n, 2)
    phi = np.cumsum(q, axis=1)
    out = np.empty((len(q), len(masses), 2))
    for k, m in enumerate(masses):
        if m.link == 0:
            out[:, k] = m.point
            continue
        a = m.link - 1
        d = m.point - robot.centres[a]
        c, s = np.cos(phi[:, a]), -np.sin(phi[:, a])
        out[:, k, 0] = moved[:, a, 0] + c * d[0] - s * d[1]
        out[:, k, 1] = moved[:, a, 1] + s * d[0] + c * d[1]
    return out


def gravity_torque(robot: Robot, q: np.ndarray, masses: list[PointMass]) -> np.ndarray:
    """Gravity's torque about each joint axis, flexion positive: (T, n), N m.
    A mass forward of a joint pulls it into flexion."""
    paths = _point_paths(robot, q, masses)
    axes = robot.joint_positions(q)
    kg = np.array([m.kg for m in masses])
    link = np.array([m.link for m in masses])
    out = np.empty((len(q), robot.n_joints))
    for j in range(robot.n_joints):
        above = link >= j + 1
        arm = paths[:, above, 0] - axes[:, j, None, 0]
        out[:, j] = G * (arm * kg[above]).sum(axis=1)
    return out


# --------------------------------------------------------------------------- #
# Actuator sizing
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class JointSizing:
    """The actuator chosen for one joint and what it must and can do.
    Forces N, torques N m, lengths m, angles rad."""

    joint: str
    site: str
    lever: pd.Series
    cylinder: pd.Series
    guide: pd.Series
    damper: pd.Series
    advance_flexes: bool  # the full-bore side drives flexion
    stroke_needed_m: float
    mechanical_range_rad: tuple[float, float]
    peak_gravity_nm: float  # largest |gravity torque| over the fitted frames
    peak_demand_nm: tuple[float, float]  # (flexion, extension) the actuator must supply, >= 0
    force_needed_n: tuple[float, float]  # (flexion, extension) incl. safety factor
    force_available_n: tuple[float, float]
    peak_speed_rad_s: float
    piston_speed_needed_mm_s: float
    shortfalls: tuple[str, ...] = ()

    @property
    def lever_arm_m(self) -> float:
        return float(self.lever.lever_arm_mm) / 1000

    @property
    def stroke_m(self) -> float:
        return float(self.cylinder.stroke_mm) / 1000

    @property
    def ok(self) -> bool:
        return not self.shortfalls

    @property
    def effort_nm(self) -> float:
        """Torque guaranteed in both directions at q = 0: the weaker side's force times the lever arm."""
        return min(self.force_available_n) * self.lever_arm_m

    @property
    def velocity_rad_s(self) -> float:
        """Joint speed at the cylinder's rated piston speed, at q = 0."""
        return float(self.cylinder.max_speed_mm_s) / 1000 / self.lever_arm_m

    def rod_position_m(self, q: np.ndarray) -> np.ndarray:
        """Rod extension from fully retracted for joint angles ``q`` (rad):
        the fitted range sits in the middle of the stroke."""
        r = self.lever_arm_m
        lo, hi = self.mechanical_range_rad
        x = r * np.tan(q) - r * np.tan(lo)
        return x if self.advance_flexes else self.stroke_m - x


@dataclass(frozen=True)
class Sizing:
    """Every joint sized, the mass model, and the gravity torques over every fitted frame."""

    joints: tuple[JointSizing, ...]
    masses: tuple[PointMass, ...]
    gravity_nm: np.ndarray  # (T, n) over all trials
    hardware: HardwareSpec
    catalog: Catalog
    shortfalls: tuple[str, ...] = field(default=())

    @property
    def ok(self) -> bool:
        return not self.shortfalls


def cylinder_forces_n(cyl: pd.Series, pressure_mpa: float) -> tuple[float, float]:
    """(advancing, retracting) force of a cylinder at gauge pressure, N: the
    bore area and the bore-minus-rod area times the pressure."""
    p = pressure_mpa * 1e6
    bore, rod = float(cyl.bore_mm) / 1000, float(cyl.rod_mm) / 1000
    full = np.pi / 4 * bore ** 2
    return p * full, p * (full - np.pi / 4 * rod ** 2)


def _smallest(rows: pd.DataFrame, column: str, at_least: float) -> pd.Series | None:
    ok = rows[rows[column] >= at_least - 1e-9]
    if ok.empty:
        return None
    return ok.sort_values([column, "unit_cost_eur", "part"]).iloc[0]


@dataclass(frozen=True)
class _Need:
    """What one joint's motion asks of its actuator."""

    lo: float
    hi: float
    q: np.ndarray  # (T,)
    qdot: np.ndarray  # (T,)
    gravity: np.ndarray  # (T,) N m, flexion positive
    upper_link_m: float


def _option(need: _Need, lever: pd.Series, cyl: pd.Series, guide: pd.Series | None, damper: pd.Series | None,
            hw: HardwareSpec) -> dict:
    """Evaluate one (lever, cylinder) choice: forces, stroke and speed against the need."""
    r = float(lever.lever_arm_mm) / 1000
    sec2 = 1.0 / np.cos(need.q) ** 2
    c = float(damper.damping_n_s_per_m) if damper is not None else 0.0
    demand = -need.gravity + c * r ** 2 * sec2 ** 2 * need.qdot  # N m the actuator supplies, flexion +
    force = demand / (r * sec2)  # rod force, N
    need_flex = hw.safety_factor * max(float(force.max()), 0.0)
    need_ext = hw.safety_factor * max(float(-force.min()), 0.0)
    adv, ret = cylinder_forces_n(cyl, hw.pressure_mpa)
    advance_flexes = need_flex >= need_ext
    avail = (adv, ret) if advance_flexes else (ret, adv)
    stroke_needed = r * (np.tan(need.hi) - np.tan(need.lo))
    speed_needed = float(np.max(np.abs(r * sec2 * need.qdot))) * 1000 if len(need.q) else 0.0
    return {"lever": lever, "cylinder": cyl, "guide": guide, "damper": damper, "r": r,
            "advance_flexes": advance_flexes, "need": (need_flex, need_ext), "avail": avail,
            "demand": (max(float(demand.max()), 0.0), max(float(-demand.min()), 0.0)),
            "stroke_needed": stroke_needed, "speed_needed": speed_needed,
            "force_ratio": min(a / n if n > 0 else np.inf for a, n in zip(avail, (need_flex, need_ext)))}


def _feasible(o: dict) -> bool:
    return (o["force_ratio"] >= 1.0 and o["cylinder"].stroke_mm / 1000 >= o["stroke_needed"] - 1e-9
            and o["guide"] is not None and o["damper"] is not None
            and o["speed_needed"] <= float(o["cylinder"].max_speed_mm_s) + 1e-9)


def _cost(o: dict) -> tuple:
    parts = [o["lever"], o["cylinder"], o["guide"], o["damper"]]
    return (sum(float(p.unit_cost_eur) for p in parts), sum(float(p.unit_mass_kg) for p in parts),
            float(o["cylinder"].bore_mm), float(o["r"]), str(o["cylinder"].part))


def _size_joint(name: str, site: str, need: _Need, catalog: Catalog, hw: HardwareSpec) -> JointSizing:
    reach = f"joint {name} (above {site}): its fitted range {np.rad2deg(need.lo):.1f}..{np.rad2deg(need.hi):.1f} deg"
    beyond = max(abs(need.lo), abs(need.hi)) > MAX_LEVER_ANGLE_RAD
    if beyond:  # size what the mechanism can reach; the joint is flagged below
        lim = MAX_LEVER_ANGLE_RAD
        need = _Need(max(need.lo, -lim), min(need.hi, lim), np.clip(need.q, -lim, lim), need.qdot, need.gravity,
                     need.upper_link_m)
    levers = catalog.rows("lever", ("lever_arm_mm", "part"))
    fitting = [lv for lv in levers
               if lv.lever_arm_mm / 1000 <= need.upper_link_m - hw.module_allowance_mm / 1000 + 1e-9]
    cylinders = [c for c in catalog.rows("cylinder", ("bore_mm", "stroke_mm", "part"))
                 if c.max_pressure_mpa >= hw.pressure_mpa]
    travel = {float(c.stroke_mm): (catalog.smallest("guide", "travel_mm", float(c.stroke_mm)),
                                   catalog.smallest("damper", "travel_mm", float(c.stroke_mm))) for c in cylinders}
    options = [_option(need, lever, cyl, *travel[float(cyl.stroke_mm)], hw)
               for lever in (fitting or levers[:1]) for cyl in cylinders]
    if not options:
        raise DataError(f"{catalog.path}: no cylinder is rated for {hw.pressure_mpa:g} MPa")
    good = [o for o in options if _feasible(o)]
    shortfalls: list[str] = []
    if good:
        best = min(good, key=_cost)
    else:
        best, shortfalls = _closest(name, site, options, fitting, need, hw)
    if beyond:
        shortfalls.insert(0, f"{reach} goes beyond the +-{np.rad2deg(MAX_LEVER_ANGLE_RAD):g} deg that a lever on a "
                             "slider can drive")
    return _sizing_of(name, site, best, need, tuple(shortfalls))


def _closest(name: str, site: str, options: list[dict], fitting: list, need: _Need,
             hw: HardwareSpec) -> tuple[dict, list[str]]:
    """No choice meets every need: the nearest one, and what it lacks."""
    who = f"joint {name} (above {site})"
    out = []
    if not fitting:
        out.append(f"{who}: no catalogue lever fits on its {need.upper_link_m * 1000:.0f} mm upper link")
    stroked = [o for o in options if o["cylinder"].stroke_mm / 1000 >= o["stroke_needed"] - 1e-9]
    if not stroked:
        o = min(options, key=lambda o: o["stroke_needed"] - o["cylinder"].stroke_mm / 1000)
        out.append(f"{who}: needs {o['stroke_needed'] * 1000:.1f} mm of stroke for "
                   f"{np.rad2deg(need.lo):.1f}..{np.rad2deg(need.hi):.1f} deg at the shortest lever "
                   f"{o['r'] * 1000:g} mm; the longest catalogue stroke is {o['cylinder'].stroke_mm:g} mm")
        return o, out
    o = max(stroked, key=lambda o: (o["force_ratio"], -_cost(o)[0]))
    if o["force_ratio"] < 1.0:
        side = 0 if o["need"][0] / max(o["avail"][0], 1e-12) >= o["need"][1] / max(o["avail"][1], 1e-12) else 1
        word = ("flexion", "extension")[side]
        out.append(f"{who}: needs {o['need'][side] * o['r']:.2f} N m of {word} torque (peak "
                   f"{o['demand'][side]:.2f} N m x safety factor {hw.safety_factor:g}); the strongest catalogue "
                   f"choice gives {o['avail'][side] * o['r']:.2f} N m (bore {o['cylinder'].bore_mm:g} mm, "
                   f"lever {o['r'] * 1000:g} mm at {hw.pressure_mpa:g} MPa)")
    if o["guide"] is None or o["damper"] is None:
        kind = "guide" if o["guide"] is None else "damper"
        out.append(f"{who}: no catalogue {kind} travels the {o['cylinder'].stroke_mm:g} mm stroke")
    if o["speed_needed"] > float(o["cylinder"].max_speed_mm_s):
        out.append(f"{who}: needs a piston speed of {o['speed_needed']:.0f} mm/s; {o['cylinder'].part} is rated "
                   f"{o['cylinder'].max_speed_mm_s:g} mm/s")
    return o, out


def _sizing_of(name: str, site: str, o: dict, need: _Need, shortfalls: tuple[str, ...]) -> JointSizing:
    r, stroke = o["r"], float(o["cylinder"].stroke_mm) / 1000
    mid = r * (np.tan(need.lo) + np.tan(need.hi)) / 2
    mech = (float(np.arctan((mid - stroke / 2) / r)), float(np.arctan((mid + stroke / 2) / r)))
    return JointSizing(
        joint=name, site=site, lever=o["lever"], cylinder=o["cylinder"],
        guide=o["guide"] if o["guide"] is not None else pd.Series(dtype=object),
        damper=o["damper"] if o["damper"] is not None else pd.Series(dtype=object),
        advance_flexes=bool(o["advance_flexes"]), stroke_needed_m=float(o["stroke_needed"]),
        mechanical_range_rad=mech, peak_gravity_nm=float(np.max(np.abs(need.gravity))) if len(need.q) else 0.0,
        peak_demand_nm=o["demand"], force_needed_n=o["need"], force_available_n=o["avail"],
        peak_speed_rad_s=float(np.max(np.abs(need.qdot))) if len(need.q) else 0.0,
        piston_speed_needed_mm_s=o["speed_needed"], shortfalls=shortfalls)


def actuator_set_kg(s: JointSizing, catalog: Catalog) -> float:
    """Mass of what rides with one joint's actuator: cylinder, lever, guide, damper."""
    parts = [s.cylinder, s.lever, s.guide, s.damper]
    return sum(float(p.unit_mass_kg) for p in parts if "unit_mass_kg" in p)


def trial_speeds(robot: Robot, hw: HardwareSpec | None = None) -> np.ndarray:
    """Joint speeds over every fitted frame, trials one after another (the
    rows of :meth:`Robot.all_q`), (T, n), rad/s: each trial filtered and
    differentiated on its own at ``hw.speed_cutoff_hz`` (the design's
    hardware settings when ``hw`` is None)."""
    cutoff = (hw or robot.hardware).speed_cutoff_hz
    return np.concatenate([joint_speed(m.q, m.rate_hz, cutoff) for m in robot.motions], axis=0)


def size_robot(robot: Robot, catalog: Catalog | None = None, hw: HardwareSpec | None = None) -> Sizing:
    """Size every joint's actuator, top joint first (each joint carries the
    actuators above it), over every fitted frame of every trial."""
    catalog = catalog or load_catalog(robot.hardware.catalog)
    hw = hw or robot.hardware
    q = robot.all_q()
    qdot = trial_speeds(robot, hw)
    n = robot.n_joints
    act_kg = np.zeros(n)
    sized: list[JointSizing | None] = [None] * n
    lengths = robot.link_lengths_m
    for j in range(n - 1, -1, -1):
        masses = structure_masses(robot, catalog, hw, act_kg)
        tau = gravity_torque(robot, q, masses)
        lo, hi = robot.needed_rad[j]
        need = _Need(float(lo), float(hi), q[:, j], qdot[:, j], tau[:, j], float(lengths[j + 1]))
        sized[j] = _size_joint(f"J{j + 1}", robot.joint_names[j], need, catalog, hw)
        act_kg[j] = actuator_set_kg(sized[j], catalog)
    masses = structure_masses(robot, catalog, hw, act_kg)
    tau = gravity_torque(robot, q, masses)
    joints = tuple(s for s in sized if s is not None)
    return Sizing(joints, tuple(masses), tau, hw, catalog, tuple(x for s in joints for x in s.shortfalls))


# --------------------------------------------------------------------------- #
# Bill of materials
# --------------------------------------------------------------------------- #
def bom_lines(robot: Robot, sizing: Sizing) -> pd.DataFrame:
    """One line per part and place: modules, actuators, guides, dampers,
    fittings, valves, fasteners and extrusion cuts."""
    cat, hw = sizing.catalog, sizing.hardware
    rows = []

    def add(where: str, part: pd.Series, qty: float, cut_mm: float | None = None, ok: bool = True) -> None:
        if cut_mm is not None:
            unit_mass = float(part.mass_per_m_kg) * cut_mm / 1000
            unit_cost = float(part.cost_per_m_eur) * cut_mm / 1000
        else:
            unit_mass, unit_cost = float(part.unit_mass_kg), float(part.unit_cost_eur)
        rows.append({"where": where, "kind": part.kind, "part": part.part, "description": part.description,
                     "quantity": int(qty), "cut_length_mm": round(cut_mm, 1) if cut_mm is not None else np.nan,
                     "unit_mass_kg": round(unit_mass, 5), "unit_cost_eur": round(unit_cost, 2),
                     "total_mass_kg": round(unit_mass * qty, 5), "total_cost_eur": round(unit_cost * qty, 2),
                     "meets_needs": ok})

    for s in sizing.joints:
        where = f"{s.joint} ({s.site})"
        for kind in _MODULE_KINDS + _PER_JOINT_KINDS:
            for _, part in cat.of(kind).iterrows():
                add(where, part, part.qty_per_joint, ok=s.ok)
        for part in (s.cylinder, s.lever, s.guide, s.damper):
            if "part" in part:
                add(where, part, 1, ok=s.ok)
    ext = cat.of("extrusion").iloc[0]
    for (start, end, _, _), cut in zip(robot.link_ends, cut_lengths_m(robot, hw)):
        if cut > 0:
            add(f"link {start}-{end}", ext, 1, cut_mm=cut * 1000)
    return pd.DataFrame(rows)


def bom_summary(lines: pd.DataFrame) -> pd.DataFrame:
    """The BOM grouped by part, for ordering: quantities and totals."""
    g = lines.groupby(["kind", "part", "description"], sort=False, as_index=False)
    out = g.agg(quantity=("quantity", "sum"), total_mass_kg=("total_mass_kg", "sum"),
                total_cost_eur=("total_cost_eur", "sum"))
    cut = g["cut_length_mm"].sum(min_count=1)["cut_length_mm"]
    out.insert(4, "total_cut_length_mm", cut.to_numpy())
    return out


def joint_table(robot: Robot, sizing: Sizing) -> pd.DataFrame:
    """The spec sheet's joint table, mm and degrees at this edge."""
    deg = np.rad2deg
    rows = []
    for j, s in enumerate(sizing.joints):
        rows.append({
            "joint": s.joint, "above_marker": s.site,
            "centre_x_mm": round(float(robot.centres[j, 0]) * 1000, 1),
            "centre_y_mm": round(float(robot.centres[j, 1]) * 1000, 1),
            "needed_min_deg": round(float(deg(robot.needed_rad[j, 0])), 2),
            "needed_max_deg": round(float(deg(robot.needed_rad[j, 1])), 2),
            "allowed_min_deg": round(float(deg(robot.allowed_rad[j, 0])), 2),
            "allowed_max_deg": round(float(deg(robot.allowed_rad[j, 1])), 2),
            "peak_speed_deg_s": round(float(deg(s.peak_speed_rad_s)), 1),
            "peak_gravity_torque_nm": round(s.peak_gravity_nm, 3),
            "flexion_demand_nm": round(s.peak_demand_nm[0], 3),
            "extension_demand_nm": round(s.peak_demand_nm[1], 3),
            "cylinder": s.cylinder.part, "bore_mm": float(s.cylinder.bore_mm), "rod_mm": float(s.cylinder.rod_mm),
            "advance_drives": "flexion" if s.advance_flexes else "extension",
            "lever_arm_mm": float(s.lever.lever_arm_mm),
            "stroke_needed_mm": round(s.stroke_needed_m * 1000, 2), "stroke_mm": float(s.cylinder.stroke_mm),
            "flexion_force_needed_n": round(s.force_needed_n[0], 1),
            "flexion_force_available_n": round(s.force_available_n[0], 1),
            "extension_force_needed_n": round(s.force_needed_n[1], 1),
            "extension_force_available_n": round(s.force_available_n[1], 1),
            "piston_speed_needed_mm_s": round(s.piston_speed_needed_mm_s, 1),
            "guide": s.guide.get("part", ""), "damper": s.damper.get("part", ""),
            "meets_needs": s.ok,
        })
    return pd.DataFrame(rows)
