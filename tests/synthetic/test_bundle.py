"""The bundled example study is exactly what its documented generator writes."""

from __future__ import annotations

from pathlib import Path

from spinedesign.api import default_problem_path
from spinedesign.study.problem import read_problem
from spinedesign.synthetic.bundle import write_bundle


def test_bundled_study_is_reproducible(tmp_path):
    shipped = default_problem_path().parent
    written = write_bundle(tmp_path)
    assert sorted(p.name for p in written) == sorted(p.name for p in shipped.iterdir() if p.is_file())
    for p in written:
        assert p.read_bytes() == (shipped / p.name).read_bytes(), f"{p.name} differs: regenerate the bundle"


def test_bundled_problem_is_valid():
    spec = read_problem(default_problem_path())
    assert spec.name == "default"
    assert len(spec.markers) == 9
    assert {t.subject for t in spec.trials} == {"S1", "S2"}
    assert {t.motion for t in spec.trials} == {"bow", "back_stretch", "arm_raise", "typing"}
    assert all(Path(spec.resolve(t.file)).is_file() for t in spec.trials)
