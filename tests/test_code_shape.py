"""Small modules of small functions: no function or method in ``src/multicup`` spans more than
:data:`MAX_FUNCTION_LINES` lines (its docstring included), and no module more than :data:`MAX_MODULE_LINES`."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "multicup"
MAX_FUNCTION_LINES = 100
MAX_MODULE_LINES = 500


def long_functions(text: str, limit: int = MAX_FUNCTION_LINES) -> list[tuple[str, int]]:
    """(name, lines) of every function of module source ``text`` longer than ``limit`` lines."""
    return [(n.name, n.end_lineno - n.lineno + 1) for n in ast.walk(ast.parse(text))
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.end_lineno - n.lineno + 1 > limit]


def test_no_function_is_longer_than_the_limit():
    found = {str(p.relative_to(SRC)): f for p in sorted(SRC.rglob("*.py")) if (f := long_functions(p.read_text()))}
    assert not found, f"split these into named steps: {found}"


def test_no_module_is_longer_than_the_limit():
    found = {str(p.relative_to(SRC)): n for p in sorted(SRC.rglob("*.py"))
             if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not found, f"split these modules: {found}"


def test_the_check_sees_a_long_function():
    body = "\n".join(f"    x{i} = {i}" for i in range(101))
    assert long_functions(f"def f():\n{body}\n\ndef g():\n    pass\n") == [("f", 102)]
