"""The linter and formatter configured in pyproject.toml ([tool.ruff]) find nothing in the repository."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def ruff(*arguments: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "ruff", *arguments], cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_ruff_finds_no_errors():
    run = ruff("check", "--output-format", "concise", ".")
    assert run.returncode == 0, run.stdout + run.stderr


def test_the_code_is_formatted():
    run = ruff("format", "--check", ".")
    assert run.returncode == 0, "run `ruff format .`:\n" + run.stdout + run.stderr
