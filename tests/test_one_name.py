"""One name, one thing: the names that once meant several things are each defined once in the package.

Every module-level (or class-level) definition in ``src/multicup`` is read with :mod:`ast`: functions,
classes and assigned constants. A name of :data:`ONCE` defined in two modules fails the test.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "multicup"

#: Names that meant two or more things before (two tuples, two layouts, two classes, three statistics).
ONCE = ("SEAL_REASONS", "DEFAULT_LAYOUT", "Frame", "summarise", "boundary_summary", "compute_maps",
        "planner_config", "pose_matrix", "pooled_prf", "boundary_prf", "file_sha256", "plan_document",
        "read_observation", "load_inputs", "PLAN_FILES", "settings_error")


def _definitions(text: str) -> list[str]:
    out = []
    for node in ast.parse(text).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            out.append(node.name)
        elif isinstance(node, ast.Assign):
            out += [t.id for t in node.targets if isinstance(t, ast.Name)]
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            out.append(node.target.id)
    return out


def defined_in(root: Path = SRC) -> dict[str, list[str]]:
    """name -> the modules (paths relative to ``root``) that define it at module level."""
    where: dict[str, list[str]] = defaultdict(list)
    for p in sorted(root.rglob("*.py")):
        for name in _definitions(p.read_text(encoding="utf-8")):
            where[name].append(str(p.relative_to(root)))
    return where


def test_each_listed_name_is_defined_at_most_once():
    where = defined_in()
    twice = {n: where[n] for n in ONCE if len(where.get(n, [])) > 1}
    assert not twice, f"names defined in more than one module: {twice}"


def test_the_check_sees_a_second_definition(tmp_path):
    (tmp_path / "a.py").write_text("SEAL_REASONS = ('sealed',)\ndef summarise(x):\n    return x\n")
    (tmp_path / "b.py").write_text("SEAL_REASONS: tuple = ('weak',)\nclass Frame:\n    pass\n")
    where = defined_in(tmp_path)
    assert where["SEAL_REASONS"] == ["a.py", "b.py"] and where["summarise"] == ["a.py"] and where["Frame"] == ["b.py"]


#: Module names that once named modules of different concepts (an object map, object-count accuracy and
#: object specs were all ``objects``; a front end, a scene generator and a 3D scene were all ``scene``;
#: the ZeroMQ client and the PyBullet client were both ``client``).
MODULES_ONCE = ("objects", "scene", "client", "report", "objects_report")


def test_these_module_names_name_one_module_each():
    stems = [p.stem for p in SRC.rglob("*.py")]
    twice = {m: stems.count(m) for m in MODULES_ONCE if stems.count(m) > 1}
    assert not twice, f"module names used by more than one module: {twice}"
