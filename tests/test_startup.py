"""What `softgrasp --help` and `softgrasp solve` of a 2D example import (issue 15, item 5): not the console's
server, the viewer, the 3D mesher or the result store's HDF5 and ParaView writers. Asserted on the module
names `python -X importtime` reports, not on timings (bench/bench_startup.py measures those)."""

from __future__ import annotations

import functools
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
SERVER_AND_VIEWER = ("sqlalchemy", "fastapi", "uvicorn", "viser", "app.server", "app.viewer")
MESHERS_3D = ("gmsh", "trimesh")
STORE_AND_EXPORT = ("h5py", "meshio", "app.store", "app.export")


@functools.cache
def imported_modules(*arguments: str) -> frozenset[str]:
    """Every module `python -m app.cli ARGUMENTS...` imports, as `-X importtime` names them."""
    process = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "app.cli", *arguments], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert process.returncode == 0, process.stderr[-2000:]
    lines = [line for line in process.stderr.splitlines() if line.startswith("import time:") and "|" in line]
    modules = {line.rsplit("|", 1)[1].strip() for line in lines}
    assert "argparse" in modules  # the report was read
    return frozenset(modules)


def among(modules: frozenset[str], packages: tuple[str, ...]) -> list[str]:
    """The modules that are one of `packages` or inside one of them."""
    return sorted(name for name in modules if any(name == package or name.startswith(package + ".") for package in packages))


def test_help_imports_neither_the_solver_nor_the_server():
    modules = imported_modules("--help")
    assert among(modules, SERVER_AND_VIEWER + MESHERS_3D + STORE_AND_EXPORT) == []
    assert among(modules, ("numpy", "scipy", "pydantic", "triangle", "solver", "hardware", "app.solve", "app.results")) == []


def test_a_command_help_imports_only_its_own_modules():
    modules = imported_modules("solve", "--help")
    assert among(modules, SERVER_AND_VIEWER + STORE_AND_EXPORT + ("numpy", "solver")) == []


@pytest.mark.parametrize("example", ["fixed_contacts", "resist_convex"])
def test_a_2d_solve_imports_no_server_viewer_3d_mesher_or_store(example):
    modules = imported_modules("solve", str(EXAMPLES / f"{example}.json"))
    assert "app.solve" in modules and "solver.mesh" in modules
    assert among(modules, SERVER_AND_VIEWER + MESHERS_3D + STORE_AND_EXPORT + ("app.pickup",)) == []


def test_scipy_optimize_is_imported_by_a_root_search_only():
    """Fixed contacts locate no event: no `brentq`, so no `scipy.optimize` (0.1-0.4 s of imports, with the
    `scipy.spatial` it imports; the 3D mesher's convex hull imports that on its own)."""
    assert among(imported_modules("solve", str(EXAMPLES / "fixed_contacts.json")), ("scipy.optimize", "scipy.spatial")) == []


def test_a_2d_solve_writing_its_result_adds_the_store_only(tmp_path):
    modules = imported_modules("solve", str(EXAMPLES / "resist_convex.json"), "-o", str(tmp_path / "result.json"))
    assert "h5py" in modules and "app.store" in modules
    assert among(modules, SERVER_AND_VIEWER + MESHERS_3D + ("meshio", "app.export", "app.pickup")) == []
