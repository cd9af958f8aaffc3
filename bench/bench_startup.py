"""Benchmark: start-up — what `softgrasp` imports for a command (issue 15, item 5), and `softgrasp solve -o`
on the §5.5 example end to end against its solve (item 1).

1. Per command (`--help`, `solve` of the 2D examples with and without `-o`, the §5.5 pickup with `-o`): the
   process's wall time, the modules it imports (the *top-level* imports `-X importtime` reports: those the
   command asks for itself, at start or on first use, each with what it pulls in) and how long they take,
   timed in a fresh process in the same order without `-X importtime` (which inflates them). Medians of
   `--repeat` runs; the bare interpreter's wall time and start-up imports are given and left out.
2. What a 2D solve imports, step by step in one fresh process (median of the runs): the CLI,
   NumPy, SciPy's sparse and dense linear algebra (the factorisation and the reduction), Triangle (the 2D
   mesher), pydantic and the scenario models, the 2D solver's modules, `solver.pickup` (which `app.results`
   imports for two `Literal` types), the result models and `app.solve`; then `scipy.optimize`, which a run
   whose contacts slide imports for `brentq`. And whether importing `brentq`'s own module,
   `scipy.optimize._zeros_py`, avoids the package (it does not: a submodule's package runs first).
3. `softgrasp solve examples/pickup_sphere.json -o` end to end against the solve itself
   (`bench.bench_store.end_to_end`: plain and instrumented processes, interleaved).

Every measured process finds the modules' bytecode cached, as an installed package has it (in a temporary
PYTHONPYCACHEPREFIX, compiled by one untimed run of each command first); `--no-bytecode-cache` measures them
compiled at every start instead, as PYTHONDONTWRITEBYTECODE=1 has it. Prints Markdown tables and writes the
raw numbers to `--json`.

    .venv/bin/python -m bench.bench_startup [--repeat 3] [--no-bytecode-cache] [--json bench/out/startup.json]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

from bench.bench_store import end_to_end

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = {
    "softgrasp --help": ["--help"],
    "softgrasp solve examples/fixed_contacts.json": ["solve", "examples/fixed_contacts.json"],
    "softgrasp solve examples/resist_convex.json": ["solve", "examples/resist_convex.json"],
    "softgrasp solve examples/resist_convex.json -o": ["solve", "examples/resist_convex.json", "-o", "{output}"],
    "softgrasp solve examples/pickup_sphere.json -o": ["solve", "examples/pickup_sphere.json", "-o", "{output}"],
}
STEPS = {
    "the CLI (`app.cli`: argparse, logging)": ["app.cli"],
    "NumPy": ["numpy"],
    "scipy.sparse, scipy.linalg, scipy.sparse.linalg": ["scipy.sparse", "scipy.linalg", "scipy.sparse.linalg"],
    "Triangle (the 2D mesher)": ["triangle"],
    "pydantic and the scenario models (`app.scenario`)": ["pydantic", "app.scenario"],
    "the 2D solver (`solver.reduced`, `solver.contact.planar`, `solver.grasp`, ...)": [
        "solver.fem",
        "solver.mesh",
        "solver.reduced",
        "solver.contact.planar",
        "solver.grasp",
        "solver.squeeze",
        "solver.resistance",
    ],
    "`solver.pickup` and the 3D contact modules (for two `Literal` types of `app.results`)": ["solver.pickup"],
    "the result models and the rest of `app.solve`": ["app.results", "app.frictional", "app.solve"],
}
ON_SLIDING = ["scipy.optimize"]

TIMED_IMPORTS = """
import importlib, json, sys, time
timings = []
for group in json.loads(sys.argv[1]):
    start = time.perf_counter()
    for name in group:
        if name not in sys.modules:
            try:
                importlib.import_module(name)
            except ImportError:  # a module its importer chose among others; what the next ones need they import
                pass
    timings.append(time.perf_counter() - start)
print(json.dumps(timings))
"""

ZEROS_ALONE = """
import json, sys, time
import numpy, scipy.sparse.linalg, scipy.linalg
start = time.perf_counter()
from scipy.optimize._zeros_py import brentq
print(json.dumps({"seconds": time.perf_counter() - start, "package_imported": "scipy.optimize" in sys.modules}))
"""


def wall(command: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(command, cwd=ROOT, check=True, capture_output=True)
    return time.perf_counter() - start


def importtime(arguments: list[str]) -> list[tuple[str, int, int, bool]]:
    """(module, self µs, cumulative µs, top-level) of every import `python -X importtime ARGUMENTS...` reports."""
    process = subprocess.run([sys.executable, "-X", "importtime", *arguments], cwd=ROOT, check=True, capture_output=True, text=True)
    imports = []
    for line in process.stderr.splitlines():
        if not line.startswith("import time:") or "self [us]" in line:
            continue
        own, cumulative, name = line.split(":", 1)[1].split("|")
        imports.append((name.strip(), int(own), int(cumulative), not name.startswith("  ")))  # nested ones are indented
    return imports


def timed_imports(groups: list[list[str]]) -> list[float]:
    """Seconds to import each group of modules, in order, in one fresh process."""
    process = subprocess.run(
        [sys.executable, "-c", TIMED_IMPORTS, json.dumps(groups)], cwd=ROOT, check=True, capture_output=True, text=True
    )
    return list(json.loads(process.stdout))


def command_row(arguments: list[str], interpreter: set[str], repeats: int) -> dict:
    command = [sys.executable, "-m", "app.cli", *arguments]
    walls = [wall(command) for _ in range(repeats)]
    imports = [record for record in importtime(command[1:]) if record[0] not in interpreter]
    top_level = [(name, cumulative) for name, _, cumulative, top in imports if top]
    seconds = [timed_imports([[name for name, _ in top_level]])[0] for _ in range(repeats)]
    packages: Counter[str] = Counter()
    for name, own, _, _ in imports:
        packages[name.split(".")[0]] += own
    return dict(
        wall_s=statistics.median(walls),
        walls_s=walls,
        imports_s=statistics.median(seconds),
        importtime_s=sum(cumulative for _, cumulative in top_level) / 1e6,
        modules=len(imports),
        top_level=top_level,
        packages=packages.most_common(),
    )


def floor(repeats: int) -> dict:
    groups = [*STEPS.values(), ON_SLIDING]
    runs = [timed_imports(groups) for _ in range(repeats)]
    steps = [statistics.median(run[k] for run in runs) for k in range(len(groups))]
    zeros = subprocess.run([sys.executable, "-c", ZEROS_ALONE], cwd=ROOT, check=True, capture_output=True, text=True)
    return dict(steps=dict(zip([*STEPS, "scipy.optimize (brentq)"], steps)), runs=runs, zeros_py=json.loads(zeros.stdout))


@contextlib.contextmanager
def bytecode(cached: bool) -> Iterator[str]:
    """The environment every measured process inherits: the modules' bytecode cached (in a temporary
    PYTHONPYCACHEPREFIX, as an installed package has it in its __pycache__) or compiled at every start (as
    PYTHONDONTWRITEBYTECODE=1 has it, which this machine's sessions set). Yields the mode's name."""
    saved = {name: os.environ.get(name) for name in ("PYTHONDONTWRITEBYTECODE", "PYTHONPYCACHEPREFIX")}
    with tempfile.TemporaryDirectory() as cache:
        if cached:
            os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
            os.environ["PYTHONPYCACHEPREFIX"] = cache
        else:
            os.environ["PYTHONDONTWRITEBYTECODE"] = "1"
            os.environ.pop("PYTHONPYCACHEPREFIX", None)
        try:
            yield "bytecode cached" if cached else "no bytecode cache (every module compiled at every start)"
        finally:
            for name, value in saved.items():
                if value is None:
                    os.environ.pop(name, None)
                else:
                    os.environ[name] = value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="runs of each measurement (medians)")
    parser.add_argument("--no-bytecode-cache", action="store_true", help="compile every module at every start (PYTHONDONTWRITEBYTECODE=1)")
    parser.add_argument("--json", type=Path, default=Path("bench/out/startup.json"), help="where to write the raw numbers")
    args = parser.parse_args()
    with bytecode(cached=not args.no_bytecode_cache) as mode:
        measure(args.repeat, mode, args.json)


def measure(repeats: int, mode: str, json_path: Path) -> None:
    with tempfile.TemporaryDirectory() as folder:
        commands = {name: [word.format(output=Path(folder) / "result.json") for word in words] for name, words in COMMANDS.items()}
        for words in commands.values():  # compiles the bytecode cache, and reads the files into the OS's page cache
            wall([sys.executable, "-m", "app.cli", *words])
        bare = statistics.median(wall([sys.executable, "-c", "pass"]) for _ in range(repeats))
        interpreter = {name for name, *_ in importtime(["-c", "pass"])}
        rows = {name: command_row(words, interpreter, repeats) for name, words in commands.items()}
    print(
        f"## Imports per command\n\n{mode.capitalize()}; medians of {repeats} runs; the bare interpreter (`python -c pass`) takes {bare:.3f} s.\n"
    )
    print("| command | process wall s | modules | imports s | under `-X importtime` s | heaviest packages (ms under `-X importtime`) |")
    print("|---|---:|---:|---:|---:|---|")
    for name, row in rows.items():
        heaviest = ", ".join(f"{package} {us / 1e3:.0f}" for package, us in row["packages"][:5])
        print(f"| `{name}` | {row['wall_s']:.2f} | {row['modules']} | {row['imports_s']:.3f} | {row['importtime_s']:.3f} | {heaviest} |")

    found = floor(repeats)
    print("\n## What a 2D solve imports, step by step (one fresh process)\n")
    print("| step | s | total s |\n|---|---:|---:|")
    total = 0.0
    for step, seconds in found["steps"].items():
        total += seconds
        print(f"| {step} | {seconds:.3f} | {total:.3f} |")
    zeros = found["zeros_py"]
    print(
        f"\n`from scipy.optimize._zeros_py import brentq` after the linear algebra: {zeros['seconds']:.3f} s; "
        f"the package `scipy.optimize` imported with it: {'yes' if zeros['package_imported'] else 'no'}.\n"
    )

    e2e = end_to_end(repeats)
    start_up = e2e["process_s"] - e2e["main_s"] - e2e["exit_s"]
    print(f"## `softgrasp solve examples/pickup_sphere.json -o` end to end ({e2e['nodes']} nodes, {e2e['frames']} frames)\n")
    print("| | s |\n|---|---:|")
    print(f"| process wall, plain | {e2e['cli_s']:.2f} |")
    print(f"| process wall, instrumented | {e2e['process_s']:.2f} |")
    print(f"| — interpreter start-up and imports | {start_up:.2f} |")
    print(f"| — the solve itself | {e2e['solve_s']:.2f} |")
    print(f"| — the rest of `main` (scenario, `write_result`, summary) | {e2e['main_s'] - e2e['solve_s']:.2f} |")
    print(f"| — interpreter exit | {e2e['exit_s']:.2f} |")
    print(f"| **ratio process wall / solve** | **{e2e['ratio']:.2f}** |")
    ratios = ", ".join(f"{run['process_s'] / run['solve_s']:.2f}" for run in e2e["runs"])
    late = sorted({name for run in e2e["runs"] for name in run["imported_in_solve"] if "." not in name})
    print(f"\nruns' ratios: {ratios}; packages first imported during the timed solve: {', '.join(late) or 'none'}\n")

    numbers = {"mode": mode, "bare_interpreter_s": bare, "commands": rows, "floor_2d": found, "end_to_end": e2e}
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(numbers, indent=1) + "\n")


if __name__ == "__main__":
    main()
