"""Reliability goal #10: atheris (libFuzzer) on the scenario parser and the mesh intake parser.

Targets, each fuzzed in its own subprocess for ``--seconds`` (libFuzzer ``-max_total_time``):

* ``scenario``: ``app.scenario.parse_scenario(bytes)``; only ``ScenarioError`` is an allowed refusal.
* ``mesh``: ``app.server.meshes.parse_mesh(bytes, stl|obj, max_faces)`` (the first input byte picks the
  type); only ``MeshError`` is an allowed refusal.

Any other exception, a hang past ``-timeout`` or memory over ``-rss_limit_mb`` is a crash: libFuzzer
writes the input to ``crash-*``/``timeout-*``/``oom-*`` in the artifact folder and the run exits non-zero.
Seeds: the bundled examples and small STL (binary, ASCII) and OBJ files.

    .venv/bin/python -m bench.fuzz_parsers --seconds 600 [--target scenario|mesh|all] [--instrument app|app+trimesh]
        [--work DIR]

Prints one JSON line per target (runs, corpus size, crash artifacts); exits 1 if any target crashed.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TARGETS = ("scenario", "mesh")
INSTRUMENT = ("app", "app+trimesh")
MESH_MAX_FACES = 5000
RSS_LIMIT_MB = 2048
INPUT_TIMEOUT_S = 10
MAX_INPUT_BYTES = 65536
DONE_LINE = re.compile(r"Done (\d+) runs in (\d+) second")


def write_seeds(target: str, corpus: Path) -> None:
    corpus.mkdir(parents=True, exist_ok=True)
    if target == "scenario":
        for example in sorted((REPO / "examples").glob("*.json")):
            (corpus / example.name).write_bytes(example.read_bytes())
        return
    import trimesh

    box = trimesh.creation.box(extents=(0.01, 0.02, 0.03))
    # First byte selects the type in the mesh target: even = STL, odd = OBJ.
    (corpus / "box-binary.stl").write_bytes(b"\x00" + box.export(file_type="stl"))
    (corpus / "box-ascii.stl").write_bytes(b"\x00" + box.export(file_type="stl_ascii").encode())
    (corpus / "box.obj").write_bytes(b"\x01" + box.export(file_type="obj").encode())


def fuzz_one(target: str, instrument: str) -> None:
    """Runs in the child process: instrument the parsers, then hand control to libFuzzer."""
    import atheris

    # Coverage feedback from our parsers; "app+trimesh" adds trimesh's STL/OBJ readers (about 10 s CPU
    # to instrument, so the short CI run leaves them out).
    include = ["app.scenario", "app.server.meshes"]
    if instrument == "app+trimesh":
        include += ["trimesh.exchange.stl", "trimesh.exchange.obj"]
    with atheris.instrument_imports(include=include):
        from app.scenario import ScenarioError, parse_scenario
        from app.server.meshes import MeshError, parse_mesh
        import trimesh.exchange.obj  # noqa: F401  (loaded lazily by trimesh.load otherwise: uninstrumented)
        import trimesh.exchange.stl  # noqa: F401

    def scenario(data: bytes) -> None:
        try:
            parse_scenario(data)
        except ScenarioError:
            pass

    def mesh(data: bytes) -> None:
        if not data:
            return
        file_type = "stl" if data[0] % 2 == 0 else "obj"
        try:
            parse_mesh(data[1:], file_type, MESH_MAX_FACES)
        except MeshError:
            pass

    atheris.Setup(sys.argv, {"scenario": scenario, "mesh": mesh}[target])
    atheris.Fuzz()


def run_target(target: str, seconds: int, work: Path, instrument: str) -> dict:
    corpus = work / target / "corpus"
    artifacts = work / target / "artifacts"
    artifacts.mkdir(parents=True, exist_ok=True)
    write_seeds(target, corpus)
    command = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--child",
        target,
        instrument,
        f"-max_total_time={seconds}",
        f"-rss_limit_mb={RSS_LIMIT_MB}",
        f"-timeout={INPUT_TIMEOUT_S}",
        f"-max_len={MAX_INPUT_BYTES}",
        f"-artifact_prefix={artifacts}/",
        "-print_final_stats=1",
        str(corpus),
    ]
    completed = subprocess.run(
        command, cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True, timeout=seconds + 300
    )
    output = completed.stdout + completed.stderr
    done = DONE_LINE.search(output)
    return {
        "target": target,
        "returncode": completed.returncode,
        "runs": int(done.group(1)) if done else None,
        "seconds": int(done.group(2)) if done else None,
        "corpus_files": sum(1 for _ in corpus.iterdir()),
        "artifacts": sorted(path.name for path in artifacts.iterdir()),
        "tail": output[-3000:] if completed.returncode != 0 else "",
    }


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        sys.argv = [sys.argv[0], *argv[3:]]
        fuzz_one(argv[1], argv[2])
        return 0
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=int, default=600, help="per target")
    parser.add_argument("--target", choices=(*TARGETS, "all"), default="all")
    parser.add_argument("--instrument", choices=INSTRUMENT, default="app+trimesh")
    parser.add_argument("--work", type=Path, help="keep corpora and crash inputs here (default: a temporary folder)")
    args = parser.parse_args(argv)
    targets = TARGETS if args.target == "all" else (args.target,)
    failed = False
    with tempfile.TemporaryDirectory(prefix="fuzz-parsers-") as scratch:
        work = args.work or Path(scratch)
        for target in targets:
            result = run_target(target, args.seconds, work, args.instrument)
            failed |= result["returncode"] != 0
            print(json.dumps(result))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
