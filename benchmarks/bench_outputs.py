"""Manufacturing outputs: actuator sizing and every export of a design.

    python benchmarks/bench_outputs.py

Measured side by side in one run, on the bundled study's 4-joint design
(fitted here once with ``--joints SACR+L4+L2+T6``):

* the gravity torque of the mass model over every fitted frame: our
  vectorised evaluation vs MuJoCo's ``mj_forward`` + ``qfrc_bias`` per frame
  on the exported MJCF (the same number by another engine; checked here);
* the whole actuator sizing (every lever and cylinder of the catalogue
  evaluated over every frame, joints sized top down), at the study's 6,115
  frames and with the motion tiled to 100,000 frames;
* each export kind from design.json, and the impression-study media.

Results go to ``benchmarks/out/outputs.json``.
"""

from __future__ import annotations

import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from spinedesign.cli import main
from spinedesign.outputs.exports import EXPORT_FILES, mjcf_bytes, write_exports
from spinedesign.robot.sizing import gravity_torque, size_robot
from spinedesign.robot.description import TrialMotion, load_design

OUT = Path(__file__).resolve().parent / "out"


def _best(fn, repeat: int = 3) -> tuple[float, object]:
    times, value = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        value = fn()
        times.append(time.perf_counter() - t)
    return min(times), value


def _mujoco_gravity(robot, sizing, q: np.ndarray) -> np.ndarray:
    import mujoco

    model = mujoco.MjModel.from_xml_string(mjcf_bytes(robot, sizing).decode())
    data = mujoco.MjData(model)
    out = np.empty_like(q)
    for t in range(len(q)):
        data.qpos[:] = q[t]
        data.qvel[:] = 0.0
        mujoco.mj_forward(model, data)
        out[t] = -data.qfrc_bias
    return out


def main_bench() -> dict:
    OUT.mkdir(exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="bench-outputs-", dir=OUT))
    design = work / "design"
    t = time.perf_counter()
    assert main(["optimize", "--joints", "SACR+L4+L2+T6", "--out", str(design)]) == 0
    optimize_s = time.perf_counter() - t
    robot = load_design(design / "design.json")
    sizing = size_robot(robot)
    q = robot.all_q()
    masses = list(sizing.masses)
    ours_s, ours = _best(lambda: gravity_torque(robot, q, masses))
    mujoco_s, theirs = _best(lambda: _mujoco_gravity(robot, sizing, q), repeat=1)
    result = {
        "frames": int(len(q)), "joints": robot.n_joints, "optimize_joints_s": round(optimize_s, 3),
        "gravity_torque": {"spinedesign_s": ours_s, "mujoco_per_frame_s": mujoco_s, "ratio": mujoco_s / ours_s,
                           "max_abs_diff_nm": float(np.abs(ours - theirs).max())},
    }
    result["sizing_s"] = _best(lambda: size_robot(robot))[0]
    reps = int(np.ceil(100_000 / len(q)))
    big = replace(robot, motions=tuple(TrialMotion(f"{m.trial}_{k}", m.subject, m.motion, m.rate_hz, m.q)
                                       for k in range(reps) for m in robot.motions))
    result["sizing_100k"] = {"frames": int(len(big.all_q())), "s": _best(lambda: size_robot(big), repeat=1)[0]}
    exports = {}
    for kind in EXPORT_FILES:
        target = work / f"export-{kind}"
        exports[kind] = _best(lambda: write_exports(robot, sizing, [kind], target, force=True))[0]
    result["export_s"] = exports
    result["export_all_s"] = _best(lambda: write_exports(robot, sizing, ["all"], work / "all", force=True))[0]
    t = time.perf_counter()
    assert main(["animate", str(design / "design.json"), "--trial", robot.motions[0].trial,
                 "--out", str(work / "anim")]) == 0
    result["animate_one_trial_s"] = time.perf_counter() - t
    t = time.perf_counter()
    assert main(["study", str(design / "design.json"), "--out", str(work / "study")]) == 0
    result["study_s"] = time.perf_counter() - t
    (OUT / "outputs.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    print(json.dumps(main_bench(), indent=2))
