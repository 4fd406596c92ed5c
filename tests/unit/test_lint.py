"""The code follows the project's lint rules (ruff, pyproject.toml: pycodestyle, pyflakes,
isort and Google docstrings, line length 100)."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_ruff_is_clean():
    ruff = Path(sys.executable).parent / "ruff"
    exe = str(ruff) if ruff.exists() else shutil.which("ruff")
    if exe is None:
        pytest.skip("ruff is not installed (it comes with the test extra)")
    paths = [p for p in ("femgran", "tests", "demos") if (ROOT / p).exists()]
    res = subprocess.run([exe, "check", *paths], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
