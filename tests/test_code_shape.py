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


#: A public function with more than this many tunables (parameters with defaults) takes all but the first
#: of them keyword-only. A ``config`` parameter is a settings object and is not counted.
MAX_TUNABLES = 3


def positional_tunables(text: str, limit: int = MAX_TUNABLES) -> list[tuple[str, int]]:
    """(name, positional tunables) of every public module-level function and public method of ``text``
    with more than ``limit`` tunables and more than one of them positional (nested functions, which bind
    loop variables through defaults, are not an interface)."""
    tree = ast.parse(text)
    defs = [n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
    defs += [m for c in tree.body if isinstance(c, ast.ClassDef) for m in c.body
             if isinstance(m, (ast.FunctionDef, ast.AsyncFunctionDef))]
    out = []
    for n in defs:
        if n.name.startswith("_"):
            continue
        a = n.args
        positional = [x.arg for x in (a.posonlyargs + a.args)[len(a.posonlyargs + a.args) - len(a.defaults):]]
        keyword = [x.arg for x, d in zip(a.kwonlyargs, a.kw_defaults, strict=True) if d is not None]
        counted = [p for p in positional if p != "config"]
        if len(counted) + len([k for k in keyword if k != "config"]) > limit and len(counted) > 1:
            out.append((n.name, len(counted)))
    return out


def test_public_functions_take_their_tunables_by_keyword():
    found = {str(p.relative_to(SRC)): f for p in sorted(SRC.rglob("*.py"))
             if "cli" not in p.relative_to(SRC).parts and (f := positional_tunables(p.read_text()))}
    assert not found, f"make these tunables keyword-only (a `*` after the first): {found}"


def test_the_check_sees_positional_tunables():
    text = ("def f(x, a=1, b=2, c=3, d=4):\n    pass\n\ndef g(x, a=1, *, b=2, c=3, d=4):\n    pass\n\n"
            "def h(x, config=None, a=1, *, b=2, c=3):\n    pass\n\n"
            "class K:\n    def m(self, a=1, b=2, c=3, d=4):\n        def inner(a=1, b=2, c=3, d=4):\n            pass\n")
    assert positional_tunables(text) == [("f", 4), ("m", 4)]
