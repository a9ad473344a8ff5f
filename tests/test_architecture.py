"""The layout by pipeline stage, checked on the source: nothing imports
upward or sideways between modes, no import hides inside a function, and
nothing outside ``modes/`` asks which mode it is."""

from __future__ import annotations

import ast
from pathlib import Path

from _paths import SRC
import pytest


#: Each stage and the rank it sits at: a module may import its own stage or
#: any stage of lower rank. The modes are siblings over their shared
#: interface (modes.base); the 3D design mode reuses the planar design mode's
#: bands, so it sits just above it; the registry (the modes package) sits above all.
RANKS = {
    "errors": 0, "interrupt": 0, "threads": 0, "__init__": 0,
    "files": 1,
    "recordings": 2,
    "study": 3,
    "kinematics": 4,
    "synthetic": 5,
    "dimension": 5,
    "modes.base": 6, "modes.paper": 6.5, "modes.design": 6.5, "modes.spatial": 6.6, "modes": 7,
    "robot": 8,
    "outputs": 9,
    "pipeline": 10,
    "impression": 11,
    "sweep": 12,
    "api": 13,
    "cli": 14,
    "__main__": 15,
}


def _stage(module: str) -> str:
    """The stage a dotted module (without the ``spinedesign.`` prefix) belongs to."""
    parts = module.split(".")
    if parts[0] == "modes" and len(parts) > 1:
        return f"modes.{parts[1]}"
    return parts[0]


def _modules() -> list[tuple[str, Path]]:
    out = []
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__" and len(parts) > 1:
            parts = parts[:-1]
        out.append((".".join(parts), path))
    return out


def _imports(path: Path) -> list[tuple[str, ast.AST, bool]]:
    """Every spinedesign module imported by ``path``: (module, node, at top level)."""
    tree = ast.parse(path.read_text())
    top = set(map(id, tree.body))
    out = []
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("spinedesign"):
            assert node.level == 0, f"{path}: relative import"
            base = node.module.removeprefix("spinedesign").lstrip(".")
            names = [base] if base else [a.name if (SRC / f"{a.name}.py").exists() or (SRC / a.name).is_dir()
                                         else "__init__" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name.removeprefix("spinedesign.") for a in node.names if a.name.startswith("spinedesign.")]
        for name in names:
            out.append((name, node, id(node) in top))
    return out


def test_every_stage_has_a_rank():
    stages = {_stage(m) for m, _ in _modules()}
    assert stages <= set(RANKS), f"stages without a rank: {sorted(stages - set(RANKS))}"


@pytest.mark.parametrize("module,path", _modules(), ids=[m for m, _ in _modules()])
def test_nothing_imports_upward(module, path):
    mine = RANKS[_stage(module)]
    for target, node, _ in _imports(path):
        theirs = RANKS[_stage(target)]
        same_stage = _stage(target) == _stage(module)
        assert same_stage or theirs < mine, (
            f"{module} (rank {mine}) imports {target} (rank {theirs}) at line {node.lineno}")


@pytest.mark.parametrize("module,path", _modules(), ids=[m for m, _ in _modules()])
def test_no_deferred_imports(module, path):
    """Imports of spinedesign sit at the top of a module, where a reader sees
    them (an import in a function hides a circle). The entry point is the
    exception: it installs the signal handlers before the heavy imports."""
    if module == "__main__":
        return
    deferred = [(t, n.lineno) for t, n, top in _imports(path) if not top]
    assert not deferred, f"{module}: imports inside functions: {deferred}"


def _mode_checks(path: Path) -> list[str]:
    """``isinstance`` on a mode's result and comparisons with a mode's name."""
    tree = ast.parse(path.read_text())
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "isinstance":
            text = ast.unparse(node)
            if "Result" in text or "Score" in text:
                found.append(f"line {node.lineno}: {text}")
        if isinstance(node, ast.Compare):
            consts = [c.value for c in ast.walk(node) if isinstance(c, ast.Constant)]
            if any(v in ("paper", "design") for v in consts):
                found.append(f"line {node.lineno}: {ast.unparse(node)}")
    return found


@pytest.mark.parametrize("module,path", [(m, p) for m, p in _modules() if _stage(m) != "modes"
                                         and not _stage(m).startswith("modes.")],
                         ids=[m for m, _ in _modules() if not _stage(m).startswith("modes")])
def test_nothing_outside_the_modes_asks_which_mode(module, path):
    assert not _mode_checks(path), f"{module}: {_mode_checks(path)}"


def test_the_check_finds_what_it_looks_for(tmp_path):
    """The scans above can fail: a planted upward import, deferred import and mode check are found."""
    bad = tmp_path / "bad.py"
    bad.write_text("from spinedesign.cli import main\n\ndef f(r, spec):\n"
                   "    from spinedesign.api import optimize\n"
                   "    return isinstance(r, DesignSearchResult) or spec.mode == 'paper'\n")
    found = _imports(bad)
    assert [(t, top) for t, _, top in found] == [("cli", True), ("api", False)]
    assert RANKS[_stage("cli")] > RANKS["files"]
    assert len(_mode_checks(bad)) == 2
