"""The code's shape by issue #9's measures, counted from the source (no import, no run).

    python benchmarks/code_shape.py [--root DIR] [--list]

Over bayesdock, samplers, sim and reports: modules over 800 lines, compiled kernels
(``@njit``/``@pjit``/``@intrinsic``) over 8 arguments, functions over 8 positional parameters
(``self``/``cls`` not counted), functions over 80 lines with and without their docstring.
``--root`` counts another checkout (an older commit's worktree, for a before/after); ``--list``
names the functions over the limits. ``tests/integration/test_architecture.py`` asserts the
four limits with :func:`shape`.
"""

from __future__ import annotations

import argparse
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("bayesdock", "samplers", "sim", "reports")
KERNELS = {"njit", "pjit", "intrinsic"}


def shape(root: Path) -> dict:
    """The counts (and the offenders) of the checkout at ``root``."""
    big, kern, many, long_all, long_code = [], [], [], [], []
    n_kernels = 0
    for pkg in PACKAGES:
        for p in sorted((root / pkg).rglob("*.py")):
            src = p.read_text()
            name = str(p.relative_to(root))
            if src.count("\n") > 800:
                big.append(name)
            for f in ast.walk(ast.parse(src)):
                if not isinstance(f, ast.FunctionDef):
                    continue
                where = f"{name}:{f.name}"
                npos = len(f.args.posonlyargs) + len(f.args.args)
                if f.args.args and f.args.args[0].arg in ("self", "cls"):
                    npos -= 1
                if any(isinstance(d, ast.Name) and d.id in KERNELS for d in f.decorator_list):
                    n_kernels += 1
                    if npos + len(f.args.kwonlyargs) > 8:
                        kern.append(where)
                if npos > 8:
                    many.append(where)
                lines = f.end_lineno - f.lineno + 1
                b0 = f.body[0]
                doc = (b0.end_lineno - b0.lineno + 1 if isinstance(b0, ast.Expr) and isinstance(b0.value, ast.Constant)
                       and isinstance(b0.value.value, str) else 0)
                if lines > 80:
                    long_all.append(where)
                if lines - doc > 80:
                    long_code.append(where)
    return {"modules_over_800_lines": big, "kernels": n_kernels, "kernels_over_8_arguments": kern,
            "functions_over_8_positional": many, "functions_over_80_lines": long_all,
            "functions_over_80_code_lines": long_code}


def main(argv=None) -> dict:
    """Print the counts; returns them."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=ROOT)
    ap.add_argument("--list", action="store_true", help="name the functions and modules over the limits")
    a = ap.parse_args(argv)
    res = shape(a.root)
    for key, val in res.items():
        if isinstance(val, int):
            print(f"{key:32s} {val}")
            continue
        print(f"{key:32s} {len(val)}")
        if a.list:
            for v in val:
                print(f"    {v}")
    return res


if __name__ == "__main__":
    main()
