"""Shared fixtures."""

from __future__ import annotations

import pytest

from spinedesign.study.fitdata import FitData
from spinedesign.synthetic.planted import PlantedData, planted_chain


@pytest.fixture(scope="session")
def planted() -> PlantedData:
    """A planted 3-joint chain: 9 markers, joints at sites (0, 3, 6), 1 mm noise,
    angles within (-3, 17) degrees; four motions of 2 s at 120 Hz (960 frames).

    Shared by many tests, so its arrays are read-only: copy before editing.
    """
    pl = planted_chain(9, (0, 3, 6), noise_m=0.001, duration_s=2.0, range_deg=(-3.0, 17.0), seed=0)
    for a in (pl.q, pl.xy, pl.clean, pl.trial_of_frame, pl.chain.centres, pl.chain.shape):
        a.setflags(write=False)
    return pl


@pytest.fixture(scope="session")
def planted_data(planted: PlantedData) -> FitData:
    """The planted chain's noisy markers as :class:`FitData`, one trial per motion."""
    return FitData(planted.xy, planted.trial_of_frame, planted.motions)


@pytest.fixture(scope="session")
def made(tmp_path_factory):
    """The bundled study's 4-joint design (SACR+L4+L2+T6), fitted once, with
    every output of ``spinedesign optimize``."""
    from spinedesign.cli import main

    out = tmp_path_factory.mktemp("made") / "design"
    assert main(["optimize", "--joints", "SACR+L4+L2+T6", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="session")
def paper_made(tmp_path_factory):
    """A paper-mode design of the bundled study (best models for 1..3 joints;
    its first joint sits on the base marker, so the base link has no length)."""
    from spinedesign.cli import main

    out = tmp_path_factory.mktemp("paper") / "design"
    assert main(["optimize", "--mode", "paper", "--max-joints", "3", "--out", str(out)]) == 0
    return out


def pytest_collection_modifyitems(items):
    """Tests that use the bundled study's designs (built once per session, a
    few seconds each) are slow, wherever they are written."""
    for item in items:
        if {"made", "paper_made"} & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)
