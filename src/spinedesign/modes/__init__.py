"""The modes: how a chain's geometry is fitted and its structures searched.

Each mode is one object satisfying :class:`spinedesign.modes.base.Mode`;
:func:`of` finds the one a problem's ``search.mode`` names. A new mode is a
new subpackage whose object is added to :data:`MODES`.
"""

from __future__ import annotations

from types import MappingProxyType

from spinedesign.modes.base import Mode
from spinedesign.modes.design.mode import DesignMode
from spinedesign.modes.paper.mode import PaperMode
from spinedesign.modes.spatial.mode import SpatialMode
from spinedesign.study.problem import ProblemSpec

MODES: MappingProxyType[str, Mode] = MappingProxyType({"design": DesignMode(), "paper": PaperMode()})

#: Design mode for 3D spines: a problem whose ``search.axes`` offer lateral bend or twist.
SPATIAL: Mode = SpatialMode()


def of(name: str) -> Mode:
    """The mode called ``name`` (a problem's ``search.mode``; design.json's ``mode``)."""
    return MODES[name]


def for_problem(spec: ProblemSpec) -> Mode:
    """The mode that runs a problem: its ``search.mode``, or the 3D design
    mode when ``search.axes`` offer more than flexion."""
    return SPATIAL if spec.search.spatial else MODES[spec.search.mode]
