"""The shape of the code, checked: imports follow the layers that pyproject.toml's import-linter
contracts state (docs/architecture.md says what each layer may import), ruff passes with the
project's rules, and the size targets of issue #9 hold (no library module over 800 lines, no
function over 80 lines, no compiled kernel over 8 arguments, no function over 8 positional
parameters), and tests reach the library's internals only through ``tests/internals.py``."""

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks import code_shape

ROOT = Path(__file__).resolve().parents[2]


def _tool(name: str) -> str:
    exe = Path(sys.executable).with_name(name)
    return str(exe) if exe.exists() else (shutil.which(name) or name)


def test_imports_follow_the_layers():
    out = subprocess.run([_tool("lint-imports"), "--no-cache"], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
    assert "0 broken" in out.stdout


def test_ruff_passes_with_the_project_config():
    """`ruff check .` with pyproject.toml's rules (the house docstring style, 120 columns)."""
    out = subprocess.run([_tool("ruff"), "check", ".", "--no-cache", "--output-format", "concise"], cwd=ROOT,
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]


# --------------------------------------------------------------------------- the shape targets of issue #9
# counted by benchmarks/code_shape.py (the same counter prints the before/after figures)

LIBRARY = code_shape.PACKAGES


@pytest.fixture(scope="module")
def shape():
    return code_shape.shape(ROOT)


def test_no_library_module_over_800_lines(shape):
    """Issue #9's size target: a module a newcomer can read (docstrings and comments count)."""
    assert not shape["modules_over_800_lines"], shape["modules_over_800_lines"]


def test_no_compiled_kernel_over_8_arguments(shape):
    """Issue #9: kernels take a few named tuples (a family's layout) instead of their arrays one by one."""
    assert shape["kernels"] > 200  # the counter sees the kernels (a decorator renamed would hide them)
    assert not shape["kernels_over_8_arguments"], shape["kernels_over_8_arguments"]


def test_no_function_over_8_positional_parameters(shape):
    """Issue #9: related values travel grouped (a tuple, a small frozen value); options are keyword-only."""
    assert not shape["functions_over_8_positional"], shape["functions_over_8_positional"]


def test_no_library_function_over_80_lines(shape):
    """Issue #9: a function a newcomer can read at once (from its def line to its end, docstring counted)."""
    assert not shape["functions_over_80_lines"], shape["functions_over_80_lines"]


def test_tests_reach_private_library_names_only_through_the_internals_helper():
    """Issue #9: a test uses a module's public names, or the internals that ``tests/internals.py``
    lists (one place to change when an internal is renamed)."""
    found = []
    for p in sorted((ROOT / "tests").rglob("*.py")):
        if p.name == "internals.py":
            continue
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in LIBRARY:
                private = [a.name for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
                if private or any(part.startswith("_") and not part.startswith("__")
                                  for part in node.module.split(".")):
                    found.append(f"{p.relative_to(ROOT)}:{node.lineno} from {node.module} import {private}")
            elif isinstance(node, ast.Import):
                found += [f"{p.relative_to(ROOT)}:{node.lineno} import {a.name}" for a in node.names
                          if a.name.split(".")[0] in LIBRARY and any(q.startswith("_") for q in a.name.split("."))]
    assert not found, found
