"""No function of the packages is longer than MAX_LINES, the cores included: a longer one is
split into named pieces. Numba kernels are exempt: splitting a compiled element loop costs calls
inside its hottest loop."""

import ast
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("services", "workers", "surrogate", "coordinator")
MAX_LINES = 80
NUMBA_DECORATORS = {"njit", "jit", "vectorize", "guvectorize", "cfunc", "stencil"}


def _decorator_name(node: ast.expr) -> str:
    target = node.func if isinstance(node, ast.Call) else node
    if isinstance(target, ast.Attribute):  # numba.njit
        return target.attr
    return getattr(target, "id", "")


def _is_numba_kernel(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    return any(_decorator_name(d) in NUMBA_DECORATORS for d in fn.decorator_list)


def long_functions(source: str, max_lines: int = MAX_LINES) -> list[tuple[str, int, int]]:
    """(name, first line, length) of every function in `source` longer than max_lines, numba
    kernels left out; a function's length runs from its `def` line to its last line."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and not _is_numba_kernel(node):
            length = node.end_lineno - node.lineno + 1
            if length > max_lines:
                out.append((node.name, node.lineno, length))
    return out


def test_the_check_sees_long_functions_and_exempts_numba_kernels():
    body = "".join(f"    x{i} = {i}\n" for i in range(MAX_LINES))
    source = (
        f"def long():\n{body}\n"
        f"@njit(cache=True)\ndef kernel():\n{body}\n"
        f"@numba.jit\ndef kernel2():\n{body}\n"
        f"class A:\n    def method(self):\n{textwrap.indent(body, '    ')}\n"
        "def short():\n    return 1\n"
    )
    assert [name for name, _, _ in long_functions(source)] == ["long", "method"]
    assert long_functions("def f():\n" + "    pass\n" * (MAX_LINES - 1)) == []


@pytest.mark.parametrize("package", PACKAGES)
def test_no_function_is_longer_than_the_limit(package):
    found = [
        f"{path.relative_to(ROOT)}:{line} {name} ({length} lines)"
        for path in sorted((ROOT / package).rglob("*.py"))
        for name, line, length in long_functions(path.read_text())
    ]
    assert not found, f"functions longer than {MAX_LINES} lines (split them): {found}"
