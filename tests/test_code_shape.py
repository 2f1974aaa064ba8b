"""The library's shape: no module over ~500 lines, no function over about 80 lines of code.

Issue 12's rule, so that a module keeps one responsibility and a function fits on a screen.
A function's length is counted from its ``def`` to its last line, less its docstring.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "radioshear"
MAX_MODULE_LINES = 500
#: "About 80": the longest function is lensfit's numba gridding kernel, 83 lines of code
#: (one loop over visibilities that numba compiles as one unit).
MAX_FUNCTION_LINES = 85

MODULES = sorted(SRC.rglob("*.py"))


def _function_lengths(tree: ast.Module):
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = node.end_lineno - node.lineno + 1
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(
                    getattr(body[0], "value", None), ast.Constant) \
                    and isinstance(body[0].value.value, str):
                n -= body[0].end_lineno - body[0].lineno + 1
            yield node.name, node.lineno, n


def test_the_library_is_found():
    assert len(MODULES) > 50


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(SRC)))
def test_module_and_function_sizes(path):
    text = path.read_text("utf-8")
    n_lines = text.count("\n") + 1
    assert n_lines <= MAX_MODULE_LINES, f"{path.name}: {n_lines} lines"
    long = [(name, line, n) for name, line, n in _function_lengths(ast.parse(text))
            if n > MAX_FUNCTION_LINES]
    assert not long, f"{path.name}: functions over {MAX_FUNCTION_LINES} lines: {long}"


def test_the_counter_sees_a_long_function():
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES + 1))
    tree = ast.parse(f'def f():\n    """Doc\n    string."""\n{body}\n')
    ((_, _, n),) = _function_lengths(tree)
    assert n == MAX_FUNCTION_LINES + 2  # def line + body, docstring excluded
