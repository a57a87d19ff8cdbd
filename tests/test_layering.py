"""The package's imports flow one way: inputs -> affordance / planner -> datasets -> simulation / training
-> cell / io -> service / evaluation -> perf -> cli.

Every ``import`` and ``from ... import`` in ``src/multicup`` (module level or inside a function: a lazy
import is still a dependency) is read with :mod:`ast`. A module may import from its own top-level
package and from packages of a lower rank, never from a higher one or from another package of the
same rank (``affordance`` and ``planner`` stay independent, as do ``sim``, ``training`` and ``view``, and
``service`` and ``evaluation``).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "multicup"

#: rank of each top-level part of the package (module or sub-package); lower ranks are more basic
LAYERS: dict[str, int] = {
    "errors": 0,
    "outputs": 1, "workers": 1, "config": 1, "gripper": 1, "geometry": 1, "images": 1,
    "types": 2,
    "affordance": 3, "planner": 3,
    "datasets": 4,
    "robot": 3,
    "sim": 5, "training": 5, "view": 5,
    "cell": 6, "io": 6,  # io: frames in (files) and the plan document out
    "service": 7,  # the server, its client and its wire format
    "evaluation": 7,  # the figures: of the network, Table 1, the object counts, the real frames
    "perf": 8,  # the benchmarks: the planner, the network, the service, and A/B across checkouts
    "cli": 9,
}
#: the public API re-exports from the core; it may import anything but the CLI
TOP = "__init__"


def _part(path: Path) -> str:
    rel = path.relative_to(SRC)
    return rel.parts[0].removesuffix(".py")


def _imported_parts(path: Path) -> list[tuple[int, str]]:
    """(line, top-level part of multicup) for every import of multicup in ``path``."""
    return _parts_in(path.read_text(encoding="utf-8"), path.relative_to(SRC).parent.parts)


def _parts_in(text: str, pkg: tuple[str, ...]) -> list[tuple[int, str]]:
    """The same for module source ``text`` inside the sub-package path ``pkg`` (e.g. ``("planner",)``)."""
    tree = ast.parse(text)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name == "multicup" or a.name.startswith("multicup."):
                    parts = a.name.split(".")
                    if len(parts) > 1:
                        out.append((node.lineno, parts[1]))
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the module's package
                base = list(pkg[: len(pkg) - node.level + 1])
                target = base + (node.module.split(".") if node.module else [])
                if target:
                    out.append((node.lineno, target[0]))
                else:  # "from . import x" at the package root
                    out.extend((node.lineno, a.name) for a in node.names)
            elif node.module and (node.module == "multicup" or node.module.startswith("multicup.")):
                parts = node.module.split(".")
                if len(parts) > 1:
                    out.append((node.lineno, parts[1]))
                else:
                    out.extend((node.lineno, a.name) for a in node.names)
    return out


def _modules() -> list[Path]:
    return sorted(p for p in SRC.rglob("*.py"))


def test_every_part_has_a_layer():
    parts = {_part(p) for p in _modules()} - {TOP, "data"}
    missing = sorted(parts - set(LAYERS))
    assert not missing, f"top-level parts without a layer in tests/test_layering.py: {missing}"


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(SRC)))
def test_imports_point_down(path: Path):
    src = _part(path)
    bad = []
    for line, dst in _imported_parts(path):
        if dst == src or dst not in LAYERS:
            continue
        if src == TOP:
            if dst == "cli":
                bad.append(f"line {line}: the public API imports the CLI")
            continue
        if LAYERS[dst] >= LAYERS[src]:
            bad.append(f"line {line}: {src} (rank {LAYERS[src]}) imports {dst} (rank {LAYERS[dst]})")
    assert not bad, f"{path.relative_to(SRC)}: " + "; ".join(bad)


def test_the_checker_sees_upward_imports():
    """The reader finds absolute, relative and lazy imports (so the test above can fail)."""
    text = "import numpy\nimport multicup.sim.world\ndef f():\n    from multicup import cell\n    from ..cli import main\n"
    assert [d for _, d in _parts_in(text, ("planner",))] == ["sim", "cell", "cli"]


def _cli_runs(text: str) -> list[int]:
    """Lines of string constants in module source ``text`` that name the CLI module (``-m multicup.cli``):
    running the CLI in a child process is a dependency on it too."""
    pattern = re.compile(r"\bmulticup\.cli\b")
    return [node.lineno for node in ast.walk(ast.parse(text))
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and pattern.search(node.value)]


@pytest.mark.parametrize("path", [p for p in _modules() if _part(p) != "cli"], ids=lambda p: str(p.relative_to(SRC)))
def test_the_library_never_runs_the_cli(path: Path):
    lines = _cli_runs(path.read_text(encoding="utf-8"))
    assert not lines, f"{path.relative_to(SRC)}: lines {lines} run multicup.cli; call the library instead"


def test_the_checker_sees_a_cli_run():
    text = 'import sys\ncmd = [sys.executable, "-m", "multicup.cli", "plan"]\nname = "multicup.service.client"\n'
    assert _cli_runs(text) == [2]
