"""mypy, configured in pyproject.toml ([tool.mypy]: solver/ with the flags of --strict), finds no type errors."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_mypy_finds_no_type_errors():
    # mypy keeps its cache in .mypy_cache/ of the checkout: a run after a small change takes about a second, a cold one ten or more.
    run = subprocess.run([sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
