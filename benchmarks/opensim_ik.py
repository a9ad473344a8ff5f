"""OpenSim inverse-kinematics baseline for the structure search benchmark.

Runs in its OWN process: the ``opensim`` wheel bundles its own libcasadi and
cannot share a process with the ``casadi`` package, so this script never
imports spinedesign (nor casadi). ``bench_search.py`` passes the data in an
.npz file and reads the results back from another .npz.

For each structure it builds the equivalent planar chain as an OpenSim model:

* a ``base`` body welded to ground at the origin;
* one body per link, its origin at the link's joint centre in the reference
  posture, connected to the link below by a PinJoint (rotation about Z, the
  normal of the sagittal XY plane: x forward, y up, z = 0);
* every marker attached to its link at its reference-posture position;
* each pin coordinate clamped to the joint range.

Our angles are forward-positive, i.e. clockwise about +z in (x, y); an OpenSim
pin angle is counter-clockwise about +Z. Hence q_ours = -q_opensim and the
OpenSim range is [-hi, -lo].

The measured markers (m) are written to a .trc with TRCFileAdapter and read
back through a MarkersReference (every weight 1). InverseKinematicsSolver
then does what InverseKinematicsTool does: ``assemble`` the first frame from
the default pose (all angles zero) and ``track`` every later frame from the
previous solution.

Input .npz keys
---------------
reference (M, 2) m; xy (F, M, 2) m; times (F,) s; starts (S, 8) int, link
start markers padded with -1; centres (S, 8, 2) m, joint centres padded with
NaN; lo_rad, hi_rad: forward-positive joint bounds (scalars); accuracy.

Output .npz keys
----------------
q (S, F, 8) forward-positive rad (NaN padded); sq_err (S, F) m^2, OpenSim's
own squared marker error summed over markers; frame_s (S, F) wall time of
each assemble/track call; setup_s (S,) model build + initSystem + solver
set-up; loop_s (S,) wall time of the whole per-frame loop; scale;
opensim_version.

Stopping rule (why ``--scale`` exists)
--------------------------------------
OpenSim's IK runs Simbody's Assembler, which minimises
``sum(w_i |r_i|^2) / (2 sum w_i)`` with L-BFGS-B. Simbody fixes L-BFGS-B's
``factr`` at 1e7, i.e. it stops when the cost falls by less than
``1e7 * eps * max(|f|, 1) ~ 2.2e-9`` per iteration; the IK ``accuracy`` only
sets the projected-gradient tolerance. In metres the cost is ~1e-6, below 1,
so that test is absolute and stops far from the optimum whatever the
accuracy. ``--scale 1000`` hands OpenSim millimetre numbers (cost ~1), which
makes the test relative; the geometry and the angles are the same.

Usage: python benchmarks/opensim_ik.py IN.npz OUT.npz [--workdir DIR]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

if "casadi" in sys.modules or "spinedesign" in sys.modules:  # pragma: no cover - guard
    raise SystemExit("opensim_ik.py must run in a process without casadi/spinedesign")

import opensim as osim  # noqa: E402


def marker_names(n_markers: int) -> list[str]:
    return [f"M{i}" for i in range(n_markers)]


def build_model(reference: np.ndarray, starts: list[int], centres: np.ndarray, lo: float, hi: float) -> osim.Model:
    """The planar chain as an OpenSim model (see module docstring)."""
    n_markers = len(reference)
    model = osim.Model()
    model.setName("chain_" + "_".join(str(s - 1) for s in starts))
    model.setGravity(osim.Vec3(0.0, 0.0, 0.0))
    inertia = osim.Inertia(1e-3, 1e-3, 1e-3)
    base = osim.Body("base", 1.0, osim.Vec3(0.0), inertia)
    model.addBody(base)
    weld = osim.WeldJoint("ground_base", model.getGround(), osim.Vec3(0.0), osim.Vec3(0.0),
                          base, osim.Vec3(0.0), osim.Vec3(0.0))
    model.addJoint(weld)
    bodies = [base]
    origins = [np.zeros(2)]  # reference-posture origin of each body, in ground
    for a, c in enumerate(centres):
        body = osim.Body(f"link{a + 1}", 1.0, osim.Vec3(0.0), inertia)
        model.addBody(body)
        loc = c - origins[-1]
        pin = osim.PinJoint(f"joint{a + 1}", bodies[-1], osim.Vec3(float(loc[0]), float(loc[1]), 0.0),
                            osim.Vec3(0.0), body, osim.Vec3(0.0), osim.Vec3(0.0))
        coord = pin.updCoordinate()
        coord.setName(f"q{a + 1}")
        coord.setDefaultValue(0.0)
        # CCW about +Z = minus our forward-positive angle.
        coord.setRangeMin(-hi)
        coord.setRangeMax(-lo)
        coord.set_clamped(True)
        model.addJoint(pin)
        bodies.append(body)
        origins.append(np.asarray(c, float))
    link_of_marker = np.searchsorted(np.asarray(starts), np.arange(n_markers), side="right")
    for i, name in enumerate(marker_names(n_markers)):
        a = int(link_of_marker[i])
        p = reference[i] - origins[a]
        model.addMarker(osim.Marker(name, bodies[a], osim.Vec3(float(p[0]), float(p[1]), 0.0)))
    model.finalizeConnections()
    return model


def names_of_markers(model: osim.Model) -> list[str]:
    ms = model.getMarkerSet()
    return [ms.get(i).getName() for i in range(ms.getSize())]


def write_trc(path: Path, xy: np.ndarray, times: np.ndarray) -> None:
    """Markers (F, M, 2) m as a .trc in metres, z = 0."""
    n_frames, n_markers, _ = xy.shape
    names = marker_names(n_markers)
    table = osim.TimeSeriesTableVec3()
    table.setColumnLabels(names)
    for k in range(n_frames):
        row = osim.RowVectorVec3(n_markers)
        for i in range(n_markers):
            row[i] = osim.Vec3(float(xy[k, i, 0]), float(xy[k, i, 1]), 0.0)
        table.appendRow(float(times[k]), row)
    rate = 1.0 / float(np.median(np.diff(times))) if n_frames > 1 else 1.0
    for key, value in (("DataRate", f"{rate:g}"), ("CameraRate", f"{rate:g}"), ("OrigDataRate", f"{rate:g}"),
                       ("Units", "m"), ("NumFrames", str(n_frames)), ("NumMarkers", str(n_markers)),
                       ("OrigDataStartFrame", "1"), ("OrigNumFrames", str(n_frames))):
        table.addTableMetaDataString(key, value)
    osim.TRCFileAdapter().write(table, str(path))


def run_structure(model: osim.Model, trc: Path, n_frames: int, accuracy: float, n_joints: int):
    """IK over every frame of the .trc. Returns (q_opensim (F, n), sq_err (F,),
    frame_s (F,), setup_s, loop_s)."""
    t0 = time.perf_counter()
    weights = osim.SetMarkerWeights()
    for name in names_of_markers(model):
        weights.cloneAndAppend(osim.MarkerWeight(name, 1.0))
    mref = osim.MarkersReference(str(trc), weights)
    coords = osim.SimTKArrayCoordinateReference()
    state = model.initSystem()
    solver = osim.InverseKinematicsSolver(model, mref, coords, math.inf)
    solver.setAccuracy(accuracy)
    times = mref.getMarkerTable().getIndependentColumn()
    if len(times) != n_frames:
        raise RuntimeError(f"trc has {len(times)} frames, expected {n_frames}")
    cs = model.getCoordinateSet()
    names = [f"q{a + 1}" for a in range(n_joints)]
    q = np.empty((n_frames, n_joints))
    err = np.empty(n_frames)
    frame_s = np.empty(n_frames)
    sq = osim.SimTKArrayDouble()
    setup_s = time.perf_counter() - t0
    t_loop = time.perf_counter()
    for k, t in enumerate(times):
        state.setTime(t)
        t1 = time.perf_counter()
        if k == 0:
            solver.assemble(state)
        else:
            solver.track(state)
        frame_s[k] = time.perf_counter() - t1
        for a, name in enumerate(names):
            q[k, a] = cs.get(name).getValue(state)
        solver.computeCurrentSquaredMarkerErrors(sq)
        err[k] = sum(sq.getElt(i) for i in range(sq.size()))
    loop_s = time.perf_counter() - t_loop
    return q, err, frame_s, setup_s, loop_s


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("inp", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--workdir", type=Path, default=None, help="where the .trc goes (default: next to OUT)")
    ap.add_argument("--scale", type=float, default=1.0,
                    help="multiply every length by this before OpenSim sees it (1000: millimetre numbers); "
                         "angles are unchanged and sq_err is returned in m^2")
    args = ap.parse_args(argv)
    osim.Logger.setLevelString("warn")
    d = np.load(args.inp)
    scale = float(args.scale)
    reference, xy, times = d["reference"] * scale, d["xy"] * scale, d["times"]
    starts, centres = d["starts"], d["centres"] * scale
    lo, hi, accuracy = float(d["lo_rad"]), float(d["hi_rad"]), float(d["accuracy"])
    n_struct, n_frames = len(starts), len(xy)
    workdir = args.workdir or args.out.parent
    workdir.mkdir(parents=True, exist_ok=True)
    trc = workdir / f"{args.out.stem}_markers.trc"
    t0 = time.perf_counter()
    write_trc(trc, xy, times)
    trc_s = time.perf_counter() - t0
    q_out = np.full((n_struct, n_frames, starts.shape[1]), np.nan)
    sq_err = np.full((n_struct, n_frames), np.nan)
    frame_s = np.full((n_struct, n_frames), np.nan)
    setup_s = np.full(n_struct, np.nan)
    loop_s = np.full(n_struct, np.nan)
    for s in range(n_struct):
        st = [int(v) for v in starts[s] if v >= 0]
        n = len(st)
        model = build_model(reference, st, centres[s, :n], lo, hi)
        t1 = time.perf_counter()
        q, err, fs, su, lp = run_structure(model, trc, n_frames, accuracy, n)
        setup_s[s] = su + (time.perf_counter() - t1 - su - lp)  # model init share
        q_out[s, :, :n] = -q  # OpenSim CCW -> ours forward-positive
        sq_err[s], frame_s[s], loop_s[s] = err / scale ** 2, fs, lp
        print(f"opensim: structure {s} ({n} joints): {lp / n_frames * 1e3:.3f} ms/frame", file=sys.stderr)
    np.savez(args.out, q=q_out, sq_err=sq_err, frame_s=frame_s, setup_s=setup_s, loop_s=loop_s,
             trc_s=trc_s, scale=scale, opensim_version=str(osim.__version__))
    return 0


if __name__ == "__main__":
    sys.exit(main())
