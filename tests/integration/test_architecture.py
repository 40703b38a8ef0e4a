"""The shape of the code, checked: imports follow the layers that pyproject.toml's import-linter
contracts state (docs/architecture.md says what each layer may import), and ruff passes with the
project's rules."""

import shutil
import subprocess
import sys
from pathlib import Path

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
