"""Goal #10, reduced: a short atheris run on each parser (the full 10-minute run is
bench/fuzz_parsers.py), plus the inputs the fuzzer found that used to escape as untyped errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from app.scenario import ScenarioError, parse_scenario
from app.server.meshes import MeshError, parse_mesh

REPO = Path(__file__).resolve().parents[2]
FUZZ_SECONDS = 5


@pytest.mark.parametrize(
    "document",
    [
        b"\xff\xfe\x00",  # a UTF-16 byte-order mark, then a truncated code unit: UnicodeDecodeError
        b"[" * 100_000,  # RecursionError in json
        b'{"a":' * 5_000,
        "[" * 100_000,
    ],
    ids=["utf16-truncated", "deep-array", "deep-object", "deep-array-str"],
)
def test_scenario_parser_refuses_undecodable_and_deeply_nested_input(document):
    with pytest.raises(ScenarioError):
        parse_scenario(document)


@pytest.mark.parametrize(
    ("data", "file_type"),
    [
        (b"\x00" * 83, "stl"),
        (b"solid x\nfacet normal 0 0 0\nendsolid", "stl"),
        (b"v 0 0 0\nf 1 2 3\n", "obj"),
        (b"v nan 0 0\nv 0 1 0\nv 1 0 0\nf 1 2 3\n", "obj"),
    ],
    ids=["short-binary-stl", "ascii-stl-no-vertices", "obj-missing-vertices", "obj-nan"],
)
def test_mesh_parser_refuses_malformed_input_with_mesh_error(data, file_type):
    with pytest.raises(MeshError):
        parse_mesh(data, file_type, max_faces=100)


def test_atheris_finds_no_crash_in_either_parser(tmp_path):
    command = [
        sys.executable,
        str(REPO / "bench" / "fuzz_parsers.py"),
        "--seconds",
        str(FUZZ_SECONDS),
        "--instrument",
        "app",
        "--work",
        str(tmp_path),
    ]
    completed = subprocess.run(
        command,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(REPO), "HOME": str(tmp_path)},
    )
    results = {r["target"]: r for r in map(json.loads, completed.stdout.splitlines())}
    assert set(results) == {"scenario", "mesh"}, completed.stdout + completed.stderr
    for result in results.values():
        assert result["returncode"] == 0 and not result["artifacts"], result
        assert result["runs"] and result["runs"] > 100, result


def test_obj_with_an_integer_over_c_long_is_a_mesh_error():
    """Found by bench/fuzz_parsers.py (mesh target, 120 s): trimesh raised OverflowError."""
    data = (REPO / "tests" / "server" / "fuzz_inputs" / "obj-int-overflow.obj").read_bytes()
    with pytest.raises(MeshError):
        parse_mesh(data, "obj", max_faces=5000)
