"""Benchmark: the result store (app.store) — what `softgrasp solve -o` costs beyond the solve, and what
a store costs to write and read against the mesh size.

1. End to end on the §5.5 example (examples/pickup_sphere.json): the wall time of `softgrasp solve ... -o`
   as a process, and of the same command in a process that times its parts (start-up and the imports: the
   CLI, `app.solve` and what the 3D solve imports on first use, imported before it so that the solve is timed
   alone; the solve itself inside `main`; the rest of `main` with `write_result`; the interpreter's exit), runs
   interleaved; the ratio is that process's wall time over its solve. And the version-1 document the CLI
   wrote before the store (the whole result as indented JSON), encoded from the same result.
2. Store size and write time per frame, and frame read time at the first and the last frame, for meshes of
   2k, 20k and 60k nodes: synthetic frames of the right size ((n, 3) float64, a smooth field of random node
   positions that changes every frame: as incompressible as the solver's), written with `StoreWriter` and
   read as `ResultStore.frame` reads them (one chunk). Each read is of a freshly opened file (the OS page
   cache is warm).
3. The compression choice: none, gzip 1 and 4 and lzf (each after the byte shuffle) on the 20k-node frames.

Prints Markdown tables and writes the raw numbers to `--json`.

    .venv/bin/python -m bench.bench_store [--repeat 3] [--sizes 2000 20000 60000] [--json bench/out/store.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np


ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "pickup_sphere.json"
FRAMES_FOR_NODES = {2000: 5000, 20000: 300, 60000: 100}
READS = 15


INSTRUMENTED_CLI = """
import json, sys, time
started = time.perf_counter()
import app.cli, app.solve  # app.solve: what the CLI imports when it solves
solve_result, solved = app.solve.solve_result, {}
import app.pickup, scipy.optimize, scipy.spatial, gmsh  # what the 3D solve imports on first use: imports, not the solve
imported = time.perf_counter()


def timed(scenario):
    before = set(sys.modules)
    start = time.perf_counter()
    solved["result"] = solve_result(scenario)
    solved["solve_s"] = time.perf_counter() - start
    solved["imported_in_solve"] = sorted(set(sys.modules) - before)
    return solved["result"]


app.solve.solve_result = timed
code = app.cli.main()  # from sys.argv, as the console script calls it
finished = time.perf_counter()
result = solved["result"]
inline = json.dumps(result.model_dump(mode="json"), indent=1, allow_nan=False)
encoded = time.perf_counter()
numbers = dict(
    import_cli_s=imported - started, main_s=finished - imported, solve_s=solved["solve_s"], inline_encode_s=encoded - finished,
    imported_in_solve=solved["imported_in_solve"],
    inline_bytes=len(inline.encode()) + 1, frames=len(result.frames), nodes=len(result.mesh.nodes), end=time.time(),
)
print(json.dumps(numbers), file=sys.stderr)
"""


def cli_run(directory: Path) -> float:
    """Wall time of `softgrasp solve EXAMPLE -o` as a process."""
    start = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "app.cli", "solve", str(EXAMPLE), "-o", str(directory / "cli.json")],
        cwd=ROOT,
        check=True,
        capture_output=True,
    )
    return time.perf_counter() - start


def instrumented_run(directory: Path) -> dict:
    """The same command in a process that times its parts: the import of the CLI, the solve inside `main`, the
    rest of `main` (reading the scenario, `write_result`, the summary) and the interpreter's exit; the
    version-1 encoding of the same result is timed after `main` and taken out of the process's wall time."""
    start = time.perf_counter()
    command = [sys.executable, "-c", INSTRUMENTED_CLI, "solve", str(EXAMPLE), "-o", str(directory / "instrumented.json")]
    process = subprocess.run(command, cwd=ROOT, check=True, capture_output=True, text=True)
    wall, ended = time.perf_counter() - start, time.time()
    numbers = json.loads(process.stderr.strip().splitlines()[-1])
    end = numbers.pop("end")
    return dict(numbers, exit_s=ended - end, process_s=wall - numbers["inline_encode_s"])


def read_frames(directory: Path) -> dict:
    """First and last frame of the CLI's store, through `open_store` (verified and not) and `frame(k)`."""
    from app.store import open_store

    timings: dict[str, list[float]] = {"open_verified": [], "open": [], "first": [], "last": []}
    for _ in range(READS):
        start = time.perf_counter()
        open_store(directory / "cli.json").close()
        timings["open_verified"].append(time.perf_counter() - start)
        start = time.perf_counter()
        with open_store(directory / "cli.json", verify=False) as store:
            opened = time.perf_counter()
            store.frame(0)
            first = time.perf_counter()
            store.frame(store.n_frames - 1)
            last = time.perf_counter()
        timings["open"].append(opened - start)
        timings["first"].append(first - opened)
        timings["last"].append(last - first)
    return {name: statistics.median(values) for name, values in timings.items()}


def end_to_end(repeats: int) -> dict:
    with tempfile.TemporaryDirectory() as folder:
        directory = Path(folder)
        cli, runs = [], []
        for _ in range(repeats):
            cli.append(cli_run(directory))
            runs.append(instrumented_run(directory))
        reads = read_frames(directory)
        sizes = {"summary_bytes": (directory / "cli.json").stat().st_size, "store_bytes": (directory / "cli.h5").stat().st_size}
    median = {key: statistics.median(run[key] for run in runs) for key in runs[0] if key != "imported_in_solve"}
    ratios = [run["process_s"] / run["solve_s"] for run in runs]  # process_s is without the version-1 encoding
    return dict(cli_s=statistics.median(cli), cli_runs_s=cli, runs=runs, ratio=statistics.median(ratios), **median, **sizes, reads=reads)


def synthetic_frames(nodes: int, frames: int) -> np.ndarray:
    """(frames, nodes, 3) float64: a smooth field of random node positions, growing and turning with k."""
    rng = np.random.default_rng(nodes)
    x = rng.uniform(-0.05, 0.05, (nodes, 3))
    k = np.arange(frames)[:, None]
    scale = 1e-3 * (1 + k) / frames
    return np.stack([scale * np.sin(40 * x[:, 0] + k / 7), scale * x[:, 1] * x[:, 2] * 400, scale * np.cos(30 * x[:, 2] - k / 5)], axis=-1)


def write_store(path: Path, fields: np.ndarray) -> dict:
    from app.store import FrameFields, StoreWriter

    start = time.perf_counter()
    with StoreWriter(path, "pickup", fields.shape[1], fields.shape[2]) as writer:
        for frame in fields:
            writer.append(FrameFields(frame))
        appended = time.perf_counter()
        reference = writer.close()
    closed = time.perf_counter()
    return dict(write_per_frame_s=(appended - start) / len(fields), close_and_hash_s=closed - appended, bytes=reference.size)


def read_store(path: Path, frames: int) -> dict:
    from app.store import DISPLACEMENTS, file_sha256

    timings: dict[str, list[float]] = {"first": [], "middle": [], "last": []}
    for _ in range(READS):
        for name, k in (("first", 0), ("middle", frames // 2), ("last", frames - 1)):
            with h5py.File(path, "r") as file:
                dataset = file[DISPLACEMENTS]
                start = time.perf_counter()
                dataset[k]
                timings[name].append(time.perf_counter() - start)
    start = time.perf_counter()
    file_sha256(path)
    return dict(**{f"read_{name}_s": statistics.median(values) for name, values in timings.items()}, sha256_s=time.perf_counter() - start)


def store_sizes(sizes: list[int]) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for nodes in sizes:
            frames = FRAMES_FOR_NODES.get(nodes, 100)
            fields = synthetic_frames(nodes, frames)
            path = Path(folder) / f"{nodes}.h5"
            row = dict(nodes=nodes, frames=frames, raw_bytes_per_frame=fields[0].nbytes, **write_store(path, fields))
            row.update(read_store(path, frames))
            path.unlink()
            rows.append(row)
    return rows


def compression_choices(nodes: int = 20000, frames: int = 30) -> list[dict]:
    fields = synthetic_frames(nodes, frames)
    choices = {
        "none": {},
        "gzip 1 + shuffle (the store's)": {"compression": "gzip", "compression_opts": 1, "shuffle": True},
        "gzip 4 + shuffle": {"compression": "gzip", "compression_opts": 4, "shuffle": True},
        "lzf + shuffle": {"compression": "lzf", "shuffle": True},
    }
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "choice.h5"
        for name, options in choices.items():
            start = time.perf_counter()
            with h5py.File(path, "w") as file:
                dataset = file.create_dataset("u", shape=fields.shape, dtype="<f8", chunks=(1, nodes, 3), **options)
                for k, frame in enumerate(fields):
                    dataset[k] = frame
            written = time.perf_counter()
            with h5py.File(path, "r") as file:
                for k in range(frames):
                    file["u"][k]
            read = time.perf_counter()
            ratio = fields.nbytes / path.stat().st_size
            rows.append(
                dict(choice=name, ratio=ratio, write_per_frame_s=(written - start) / frames, read_per_frame_s=(read - written) / frames)
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="CLI runs and solves, interleaved")
    parser.add_argument("--sizes", type=int, nargs="+", default=list(FRAMES_FOR_NODES))
    parser.add_argument("--json", type=Path, default=Path("bench/out/store.json"), help="where to write the raw numbers")
    args = parser.parse_args()

    e2e = end_to_end(args.repeat)
    print(f"## End to end: `softgrasp solve {EXAMPLE.relative_to(ROOT)} -o` ({e2e['nodes']} nodes, {e2e['frames']} frames)\n")
    print(f"Medians of {args.repeat} runs of each, interleaved.\n")
    print("| | s |\n|---|---:|")
    start_up = e2e["process_s"] - e2e["main_s"] - e2e["exit_s"]
    print(f"| `softgrasp solve -o`, process wall | {e2e['cli_s']:.2f} |")
    print(f"| the same, instrumented: process wall | {e2e['process_s']:.2f} |")
    print(f"| — interpreter start-up and the imports (the CLI, the solver) | {start_up:.2f} |")
    print(f"| — the solve itself (`solve_result` inside `main`) | {e2e['solve_s']:.2f} |")
    print(f"| — the rest of `main`: scenario, `write_result` (summary + store), summary | {e2e['main_s'] - e2e['solve_s']:.2f} |")
    print(f"| — interpreter exit | {e2e['exit_s']:.2f} |")
    print(f"| **ratio process wall / solve** (median of the runs' ratios) | **{e2e['ratio']:.2f}** |")
    print(f"| before the store: encoding the version-1 document of the same result | {e2e['inline_encode_s']:.3f} |")
    solves = ", ".join(f"{run['solve_s']:.2f}" for run in e2e["runs"])
    plain = ", ".join(f"{t:.2f}" for t in e2e["cli_runs_s"])
    instrumented = ", ".join(f"{run['process_s']:.2f}" for run in e2e["runs"])
    print(f"\nruns: plain CLI {plain} s; instrumented {instrumented} s, of which the solve {solves} s\n")
    print("| file | bytes |\n|---|---:|")
    print(f"| version-1 document (before) | {e2e['inline_bytes']:,} |")
    print(f"| summary (version 2) | {e2e['summary_bytes']:,} |")
    print(f"| store | {e2e['store_bytes']:,} |")
    reads = e2e["reads"]
    print("\n| `open_store` + SHA-256 | `open_store(verify=False)` | `frame(0)` | `frame(last)` |\n|---:|---:|---:|---:|")
    print(
        f"| {1e3 * reads['open_verified']:.2f} ms | {1e3 * reads['open']:.2f} ms | {1e3 * reads['first']:.3f} ms | {1e3 * reads['last']:.3f} ms |"
    )

    sizes = store_sizes(args.sizes)
    print("\n## Store size, write and read against the mesh size (synthetic frames)\n")
    print(
        "| nodes | frames | raw MB/frame | stored MB/frame | ratio | write ms/frame | close + SHA-256 s | read first ms | "
        "read middle ms | read last ms | SHA-256 of the file s |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for row in sizes:
        stored = row["bytes"] / row["frames"]
        print(
            f"| {row['nodes']:,} | {row['frames']:,} | {row['raw_bytes_per_frame'] / 1e6:.3f} | {stored / 1e6:.3f} | "
            f"{row['raw_bytes_per_frame'] / stored:.2f} | {1e3 * row['write_per_frame_s']:.2f} | {row['close_and_hash_s']:.2f} | "
            f"{1e3 * row['read_first_s']:.2f} | {1e3 * row['read_middle_s']:.2f} | {1e3 * row['read_last_s']:.2f} | {row['sha256_s']:.2f} |"
        )

    choices = compression_choices()
    print("\n## Compression (20,000 nodes, 30 frames)\n")
    print("| filter | ratio | write ms/frame | read ms/frame |\n|---|---:|---:|---:|")
    for row in choices:
        print(f"| {row['choice']} | {row['ratio']:.2f} | {1e3 * row['write_per_frame_s']:.2f} | {1e3 * row['read_per_frame_s']:.2f} |")

    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"end_to_end": e2e, "sizes": sizes, "compression": choices}, indent=1) + "\n")


if __name__ == "__main__":
    main()
