"""API latency and throughput of the operator console on 127.0.0.1 (uvicorn, SQLite).

    .venv/bin/python -m bench.bench_console [--clients 50] [--duration-s 60] [--wrk] [--in-process]

By default the server is `softgrasp serve` in its own process, as operators run it, and this script
is the client. `--in-process` hosts uvicorn in a thread of this process instead (as the tests do):
there every keep-alive response waits ~40 ms, an artefact of the thread-hosted server, not of the app.

Cases: the reliability goal's own check, locust 2.47 `--headless -u 50 -r 10 -t 60s --csv` over the
authenticated mixed reads (`bench/locust_console.py`; locust is installed on first use into
`.venv-bench`, apart from the app's environment); with `--wrk` the same mix and two single endpoints
from wrk (Debian package `wrk`), a C client, with one thread: a second wrk thread competes with the
server for the 2 cores and alone tripled the measured p99; POST /stop while a solve loads a CPU; the
429 of a full solver queue; a login (Argon2id at the default cost).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import logging
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import httpx

from app.server.settings import ServerSettings
from tests.server.console import Console, live_server, slow_scenario

log = logging.getLogger("bench_console")
ROOT = Path(__file__).resolve().parent.parent
LOCUST_VERSION = "2.47.0"
# Without TCP_NODELAY on the client, keep-alive requests wait ~40 ms for delayed ACKs (a client artefact).
NODELAY = [(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)]


@contextlib.contextmanager
def served_process(data_dir: Path) -> Iterator[tuple[str, list[str]]]:
    """`softgrasp serve` on a free port with an empty store; yields (base URL, the lines it printed)."""
    command = [sys.executable, "-m", "app.cli", "serve", "--data", str(data_dir), "--port", "0", "--no-viewer"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    lines: list[str] = []
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            line = process.stdout.readline()
            if not line:
                raise RuntimeError(f"softgrasp serve exited: {lines}")
            lines.append(line.strip())
            if line.startswith("softgrasp console:"):
                yield line.split()[2].rstrip("/"), lines
                return
        raise RuntimeError("softgrasp serve did not print its URL within 60 s")
    finally:
        process.terminate()
        process.wait(timeout=20)


WRK_MIXED_READS = """
paths = {%s}
counter = 0
request = function()
  counter = counter + 1
  return wrk.format("GET", paths[(counter %% #paths) + 1])
end
"""


def wrk_rows(url: str, authorization: str, read_paths: list[str], clients: int, duration_s: float) -> list[tuple]:
    """wrk (C, 1 thread): the mixed reads, a small endpoint and a listing alone: the server's own capacity."""
    rows = []
    with tempfile.NamedTemporaryFile("w", suffix=".lua", delete=False) as script:
        script.write(WRK_MIXED_READS % ", ".join(f'"{path}"' for path in read_paths))
    cases = [
        ("mixed reads", ["-s", script.name], url),
        ("GET /api/v1/info", [], url + "/api/v1/info"),
        ("GET /api/v1/scenarios", [], url + "/api/v1/scenarios"),
    ]
    for name, extra, target in cases:
        command = ["wrk", "-t1", f"-c{clients}", f"-d{duration_s:g}s", "--latency", "-H", f"Authorization: {authorization}", *extra, target]
        report = subprocess.run(command, capture_output=True, text=True, timeout=duration_s + 30).stdout

        def value(prefix: str) -> str:
            return report.split(prefix, 1)[1].split()[0]

        count = int(report.split(" requests in ", 1)[0].split()[-1])
        errors = int(value("Non-2xx or 3xx responses:")) if "Non-2xx" in report else 0
        rows.append(
            (
                f"wrk {name}, {clients} connections, {duration_s:g} s",
                count,
                wrk_milliseconds(value(" 50%")),
                wrk_milliseconds(value(" 99%")),
                float(value("Requests/sec:")),
                errors,
            )
        )
    Path(script.name).unlink()
    return rows


def wrk_milliseconds(text: str) -> float:
    """wrk's '850.00us', '12.5ms' or '1.20s' in milliseconds."""
    for suffix, scale in (("us", 1e-3), ("ms", 1.0), ("s", 1e3)):
        if text.endswith(suffix):
            return float(text[: -len(suffix)]) * scale
    raise ValueError(f"unexpected wrk duration {text!r}")


def percentile(values: list[float], fraction: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(fraction * (len(ordered) - 1))))]


def read_paths(run_id: int) -> list[str]:
    return ["/api/v1/scenarios", "/api/v1/runs", f"/api/v1/runs/{run_id}", "/api/v1/info", "/api/v1/executions"]


def locust_executable() -> Path:
    """locust in `.venv-bench` (created on first use from the package registry), not in the app's environment."""
    venv = ROOT / ".venv-bench"
    executable = venv / "bin" / "locust"
    if not executable.exists():
        log.warning("installing locust %s into %s", LOCUST_VERSION, venv)
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        installed = subprocess.run(
            [str(venv / "bin" / "pip"), "install", "-q", f"locust=={LOCUST_VERSION}"], capture_output=True, text=True
        )
        if installed.returncode != 0:
            raise RuntimeError(f"pip install locust=={LOCUST_VERSION} failed:\n{installed.stderr[-2000:]}")
    return executable


def locust_row(url: str, authorization: str, read_paths: list[str], clients: int, duration_s: float) -> tuple:
    """The goal's check: locust --headless -u N -r 10 -t DURATION --csv, mixed reads, no think time."""
    with tempfile.TemporaryDirectory(prefix="bench-locust-") as folder:
        prefix = Path(folder) / "console"
        environment = dict(os.environ, CONSOLE_READ_PATHS=",".join(read_paths), CONSOLE_AUTHORIZATION=authorization)
        subprocess.run(
            [
                str(locust_executable()),
                "-f",
                str(ROOT / "bench" / "locust_console.py"),
                "--headless",
                "-u",
                str(clients),
                "-r",
                "10",
                "-t",
                f"{duration_s:g}s",
                "--csv",
                str(prefix),
                "-H",
                url,
                "--only-summary",
                "--loglevel",
                "WARNING",
            ],
            env=environment,
            check=True,
            capture_output=True,
            timeout=duration_s + 60,
        )
        with open(f"{prefix}_stats.csv", newline="") as table:
            total = next(row for row in csv.DictReader(table) if row["Name"] == "Aggregated")
    return (
        f"locust mixed reads, {clients} users, {duration_s:g} s",
        int(total["Request Count"]),
        float(total["50%"]),
        float(total["99%"]),
        float(total["Requests/s"]),
        int(total["Failure Count"]),
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--duration-s", type=float, default=60.0)
    parser.add_argument("--in-process", action="store_true", help="host uvicorn in a thread of this process")
    parser.add_argument("--wrk", action="store_true", help="also load two read endpoints with wrk (Debian package wrk)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    data = Path(tempfile.mkdtemp(prefix="bench-console-"))
    settings = ServerSettings(data_dir=data / "data", viewer=False, solver_workers=1, solver_queue_size=0, login_attempts_per_minute=1000)
    rows = []
    server = live_server(settings) if args.in_process else served_process(data / "data")
    with (
        server as (url, announcements),
        httpx.Client(base_url=url, timeout=30.0, transport=httpx.HTTPTransport(socket_options=NODELAY)) as client,
    ):
        running = Console(client, announcements)
        run_id = running.solved_run()
        began = time.perf_counter()
        running.login("admin", "admin-password-for-tests")
        rows.append(("login (Argon2id m=64 MiB, t=3)", 1, (time.perf_counter() - began) * 1000, None, None, 0))
        paths = read_paths(run_id)
        rows.append(locust_row(url, running.admin["Authorization"], paths, args.clients, args.duration_s))
        if args.wrk:
            rows.extend(wrk_rows(url, running.admin["Authorization"], paths, args.clients, args.duration_s))
        slow = running.start_run(running.create_scenario("bench-slow", slow_scenario(0.0005))).json()["id"]
        while running.run(slow)["state"] != "solving":
            time.sleep(0.02)
        queued = []
        example = running.scenario_id("resist_convex")
        for _ in range(20):  # fill the solver queue, whatever its size
            response = running.start_run(example)
            if response.status_code == 429:
                break
            queued.append(response.json()["id"])
        stops, full = [], []
        for _ in range(50):
            began = time.perf_counter()
            assert client.post("/api/v1/stop", headers=running.admin).status_code == 200
            stops.append(time.perf_counter() - began)
            began = time.perf_counter()
            assert running.start_run(example).status_code == 429
            full.append(time.perf_counter() - began)
        for run_id in [slow, *queued]:
            client.post(f"/api/v1/runs/{run_id}/cancel", headers=running.admin)
        rows.append(("POST /stop while a solve runs", 50, statistics.median(stops) * 1000, percentile(stops, 0.99) * 1000, None, 0))
        rows.append(("POST /runs, queue full -> 429", 50, statistics.median(full) * 1000, percentile(full, 0.99) * 1000, None, 0))
    print("| case | requests | median ms | p99 ms | req/s | errors |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, count, median_ms, p99_ms, rate, errors in rows:
        print(
            f"| {name} | {count} | {median_ms:.1f} | {'' if p99_ms is None else f'{p99_ms:.1f}'} | "
            f"{'' if rate is None else f'{rate:.0f}'} | {errors} |"
        )


if __name__ == "__main__":
    main()
