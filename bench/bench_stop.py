"""STOP latency while the console is loaded: a login flood and 50 readers (issue 11, "Tests and benchmarks").

    .venv/bin/python -m bench.bench_stop [--stops 200] [--duration-s 30] [--py-spy]

The server is `softgrasp serve` in its own process with its default settings (Argon2id m = 64 MiB, t = 3,
the production cost; the default login limits and password-hash pool), started on an empty store by
`bench.bench_console.served_process`; the first admin is set up as the console tests do. This process is
the STOP client: it sends `--stops` anonymous STOPs, to STOP's own port (`--via lane`, the URL from
GET /api/v1/stop/lane) and to `POST /api/v1/stop` on the console's port (`--via api`), spread over `--duration-s` with random
gaps, alternately on one kept-alive connection and on a new connection each, and times each from send to
full response. A second thread, on a connection of its own, reads each latch (GET /api/v1/stop) and
clears it (`POST /api/v1/stop/clear`, operator token, untimed; on its own thread so that a slow clear
does not stretch the schedule; a STOP that finds the latch still engaged engages it again, the same
path). The latch's `stopped_at` (the server's clock, on the same host) tells when the gate latched:
"latched after" is from the send to then; the rest of a STOP's time is the stop lane, the durable
(fsync'ed) latch write and the answer's way back through the event loop. The load runs in a second
process under `nice -n 10` (asyncio streams, one kept-alive connection per client) and counts the
status of every request:

- idle: no load (the baseline);
- reads: 50 clients GET /api/v1/scenarios, /api/v1/runs, /api/v1/info with a valid token, no think time;
- login flood, 1 address: 60 anonymous clients POST /api/v1/auth/token with random usernames and
  passwords from 127.0.0.1, as the issue measured it (the per-address limit answers 429 after 20);
- login flood, 60 addresses: the same from 127.0.0.2 … 127.0.0.61, one each, so that the per-address
  limit does not hold them back and every attempt reaches the password-hash pool (its cap answers 429).

Goals: STOP p99 <= 50 ms under each load on STOP's own port (the console's port is measured for comparison), and no 5xx from any route in any case (429 from the login
flood is expected). Exits 1 if a goal fails. `--py-spy` records the server (non-blocking, collapsed
stacks) during each loaded case into the bench's data folder and prints the busiest frames. The last
column is the server's main thread (uvicorn's event loop, where STOP is handled) from /proc/PID/schedstat:
the share of the time it ran, and the share it was runnable but waited for a CPU (the machine's load).
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import json
import os
import queue
import random
import re
import socket
import string
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import httpx

STOP_GOAL_P99_MS = 50.0
READ_PATHS = ["/api/v1/scenarios", "/api/v1/runs", "/api/v1/info"]
LOGIN = "POST /api/v1/auth/token"
AUTHORIZATION_VARIABLE = "BENCH_STOP_AUTHORIZATION"


@dataclass(frozen=True)
class Case:
    name: str
    load: str | None = None  # "reads", "flood" or None
    clients: int = 0
    addresses: int = 1  # the flood's distinct client addresses (127.0.0.1, or 127.0.0.2 onwards)
    via: str = "lane"  # "lane": STOP's own port (GET /api/v1/stop/lane); "api": POST /api/v1/stop on the console's port


@dataclass
class Measured:
    case: Case
    stops: list[tuple[float, bool]] = field(default_factory=list)  # (seconds, on a new connection)
    latched_after: list[float] = field(default_factory=list)  # seconds from the send to the server's stopped_at
    statuses: collections.Counter = field(default_factory=collections.Counter)  # (route, status) -> count
    load_requests: int = 0
    load_seconds: float = 0.0
    server_cpu: float = 0.0  # server CPU seconds / wall seconds while the STOPs ran
    loop_on_cpu: float = 0.0  # the server's main thread (uvicorn's event loop): share of wall time running
    loop_waiting: float = 0.0  # ... and share of wall time runnable but waiting for a CPU (the machine's contention)
    clear_ms: list[float] = field(default_factory=list)
    refusals: collections.Counter = field(default_factory=collections.Counter)  # the probe's non-200 answers' details


# ---- the load generator (its own process, niced) --------------------------------------------------------


def random_text(length: int) -> str:
    return "".join(random.choices(string.ascii_letters + string.digits, k=length))


class RawClient:
    """One kept-alive HTTP/1.1 connection on asyncio streams: a few tens of µs of client CPU per request, where
    httpx takes ~1 ms; the load runs niced on a shared machine, and httpx alone kept 50 readers near 40 req/s."""

    def __init__(self, host: str, port: int, local_address: str) -> None:
        self.host, self.port, self.local_address = host, port, local_address
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def request(self, method: str, path: str, headers: dict[str, str], body: bytes = b"") -> int:
        if self.writer is None:
            self.reader, self.writer = await asyncio.open_connection(self.host, self.port, local_addr=(self.local_address, 0))
            self.writer.get_extra_info("socket").setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        lines = [
            f"{method} {path} HTTP/1.1",
            f"Host: {self.host}:{self.port}",
            f"Content-Length: {len(body)}",
            *(f"{name}: {value}" for name, value in headers.items()),
        ]
        try:
            self.writer.write(("\r\n".join(lines) + "\r\n\r\n").encode() + body)
            head = await self.reader.readuntil(b"\r\n\r\n")
            status_line, *header_lines = head.decode("latin-1").split("\r\n")
            fields = {name.strip().lower(): value.strip() for name, _, value in (line.partition(":") for line in header_lines if line)}
            if "content-length" not in fields:
                raise ConnectionError(f"no Content-Length in the answer ({fields.get('transfer-encoding')})")
            await self.reader.readexactly(int(fields["content-length"]))
            if fields.get("connection", "").lower() == "close":
                await self.close()
            return int(status_line.split()[1])
        except BaseException:
            await self.close()
            raise

    async def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = self.reader = None


async def load_clients(kind: str, url: str, clients: int, addresses: int) -> None:
    """Run ``clients`` clients until a line arrives on stdin; print 'ready' once each has had an answer, then the counts."""
    authorization = os.environ.get(AUTHORIZATION_VARIABLE, "")
    host, port = url.removeprefix("http://").split(":")
    counts: collections.Counter = collections.Counter()
    done = asyncio.Event()
    answered: set[int] = set()
    ready = asyncio.Event()

    def note(index: int, route: str, outcome: str) -> None:
        counts[(route, outcome)] += 1
        if index not in answered:
            answered.add(index)
            if len(answered) == clients:
                ready.set()

    async def client_loop(index: int) -> None:
        local = "127.0.0.1" if addresses <= 1 else f"127.0.0.{2 + index % addresses}"
        client = RawClient(host, int(port), local)
        turn = index
        while not done.is_set():
            if kind == "flood":
                route = LOGIN
                body = json.dumps({"username": random_text(12), "password": random_text(16)}).encode()
                request = client.request("POST", "/api/v1/auth/token", {"Content-Type": "application/json"}, body)
            else:
                path = READ_PATHS[turn % len(READ_PATHS)]
                turn += 1
                route = f"GET {path}"
                request = client.request("GET", path, {"Authorization": authorization})
            try:
                outcome = str(await asyncio.wait_for(request, 60.0))
            except (OSError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, TimeoutError, ValueError) as error:
                outcome = type(error).__name__
            note(index, route, outcome)
        await client.close()

    async def announce_ready() -> None:
        try:  # every client answered once, or 60 s passed (the counts will show what did not answer)
            await asyncio.wait_for(ready.wait(), 60.0)
        except TimeoutError:
            pass
        print("ready", flush=True)

    async def wait_for_done() -> None:
        await asyncio.get_running_loop().run_in_executor(None, sys.stdin.readline)
        done.set()

    began = time.perf_counter()
    announcer = asyncio.create_task(announce_ready())
    await asyncio.gather(wait_for_done(), *(client_loop(index) for index in range(clients)))
    announcer.cancel()
    print(
        json.dumps(
            {"seconds": time.perf_counter() - began, "counts": [[route, outcome, count] for (route, outcome), count in counts.items()]}
        ),
        flush=True,
    )


def run_load(args: argparse.Namespace) -> None:
    try:
        import uvloop  # noqa: PLC0415

        uvloop.install()
    except ImportError:
        pass
    asyncio.run(load_clients(args.load, args.url, args.clients, args.addresses))


# ---- the STOP prober (this process) -----------------------------------------------------------------------


def server_pid(data_dir: Path) -> int | None:
    """The pid of the `softgrasp serve --data DATA_DIR` this bench started (found by its unique data folder)."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            command = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"serve" in command and str(data_dir).encode() in command:
            return int(entry.name)
    return None


def cpu_seconds(pid: int | None) -> float:
    if pid is None:
        return 0.0
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def schedstat(pid: int | None) -> tuple[float, float]:
    """Seconds the main thread of ``pid`` has run and has waited, runnable, for a CPU (/proc/PID/schedstat)."""
    if pid is None:
        return 0.0, 0.0
    running, waiting, _ = Path(f"/proc/{pid}/schedstat").read_text().split()
    return int(running) / 1e9, int(waiting) / 1e9


def start_load(case: Case, url: str, authorization: str) -> subprocess.Popen:
    command = [
        "nice",
        "-n",
        "10",
        sys.executable,
        "-m",
        "bench.bench_stop",
        "--load",
        case.load,
        "--url",
        url,
        "--clients",
        str(case.clients),
        "--addresses",
        str(case.addresses),
    ]
    load = subprocess.Popen(
        command,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=dict(os.environ, **{AUTHORIZATION_VARIABLE: authorization}),
        cwd=Path(__file__).resolve().parent.parent,
    )
    line = load.stdout.readline().strip()
    if line != "ready":
        load.kill()
        raise RuntimeError(f"the {case.load} load did not start: {line!r}")
    return load


def stop_load(load: subprocess.Popen, measured: Measured) -> None:
    load.stdin.write("done\n")
    load.stdin.flush()
    report = json.loads(load.stdout.readline())
    load.wait(timeout=120)
    measured.load_seconds = report["seconds"]
    for route, outcome, count in report["counts"]:
        measured.statuses[(route, outcome)] += count
        measured.load_requests += count


def probe(url: str, stop_url: str, authorization: str, stops: int, duration_s: float, measured: Measured) -> None:
    """``stops`` STOPs spread over ``duration_s`` with random gaps; a second thread reads and clears each latch.

    The clears (thread pool, a store write) can take seconds under load; on their own thread they do not
    stretch the STOPs' schedule. A STOP that finds the latch still engaged engages it again (a new stop id,
    the same path). "latched after" is kept for a STOP whose own record GET /stop still showed.
    """
    from bench.bench_console import NODELAY  # noqa: PLC0415

    def client() -> httpx.Client:
        return httpx.Client(base_url=url, timeout=30.0, transport=httpx.HTTPTransport(socket_options=NODELAY))

    operator = {"Authorization": authorization}
    lock = threading.Lock()
    stopped: queue.Queue = queue.Queue()

    def count(route: str, outcome: str) -> None:
        with lock:
            measured.statuses[(route, outcome)] += 1

    def read_and_clear(clearing: httpx.Client) -> None:
        while (item := stopped.get()) is not None:
            stop_id, sent_at = item
            try:
                state = clearing.get("/api/v1/stop", headers=operator)
                count("GET /api/v1/stop", str(state.status_code))
                record = state.json() if state.status_code == 200 else {}
                if record.get("stop_id") == stop_id and record.get("engaged"):
                    measured.latched_after.append(datetime.fromisoformat(record["stopped_at"]).timestamp() - sent_at)
                if not record.get("engaged") or not stopped.empty():
                    continue  # a later STOP is waiting: clear after that one
                began = time.perf_counter()
                response = clearing.post(
                    "/api/v1/stop/clear", headers=operator, json={"reason": f"bench_stop: cleared after stop {stop_id}"}
                )
                measured.clear_ms.append((time.perf_counter() - began) * 1000)
                count("POST /api/v1/stop/clear", str(response.status_code))
                if response.status_code != 200:
                    with lock:
                        measured.refusals[f"clear {response.status_code}: {response.text[:160]}"] += 1
            except httpx.HTTPError as error:
                count("GET or clear", type(error).__name__)

    mean_gap_s = duration_s / stops
    with client() as kept, client() as clearing:
        clearing.get("/api/v1/stop", headers=operator)  # open both connections before the first STOP
        kept.get("/api/v1/info", headers=operator)
        kept.options(stop_url)  # the kept-alive connection to the STOP URL's port, opened before the first STOP
        clearer = threading.Thread(target=read_and_clear, args=(clearing,), daemon=True)
        clearer.start()
        due = time.perf_counter()
        for index in range(stops):
            due += random.uniform(0.25, 1.75) * mean_gap_s
            time.sleep(max(0.0, due - time.perf_counter()))
            new_connection = index % 2 == 1
            fresh = client() if new_connection else None
            sent_at = time.time()
            began = time.perf_counter()
            try:
                response = (fresh or kept).post(stop_url)
                outcome = str(response.status_code)
                if response.status_code == 200:
                    stopped.put((response.json()["stop_id"], sent_at))
                    if not response.json()["latch_durable"]:
                        outcome = "200 latch not durable"
            except httpx.HTTPError as error:
                outcome = type(error).__name__
            measured.stops.append((time.perf_counter() - began, new_connection))
            count("POST /api/v1/stop", outcome)
            if fresh is not None:
                fresh.close()
        stopped.put(None)
        clearer.join(timeout=120)


def py_spy_record(pid: int, seconds: float, output: Path) -> subprocess.Popen | None:
    executable = Path(sys.executable).parent / "py-spy"
    if not executable.exists():
        print(f"py-spy is not in {executable.parent}; no profile", file=sys.stderr)
        return None
    return subprocess.Popen(
        [
            str(executable),
            "record",
            "--pid",
            str(pid),
            "--nonblocking",
            "--threads",
            "--duration",
            str(int(seconds) + 1),
            "--format",
            "raw",
            "--output",
            str(output),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def busiest_frames(collapsed: Path, top: int = 12) -> list[tuple[str, float]]:
    """From py-spy's collapsed stacks (active samples only): the share of samples per thread and innermost frame."""
    leaves: collections.Counter = collections.Counter()
    total = 0
    for line in collapsed.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        frames = stack.split(";")
        thread = re.sub(r"thread \(\d+\):? ?", "", frames[0]) or "unnamed thread"
        leaves[f"{thread} :: {frames[-1]}"] += int(count)
        total += int(count)
    return [(frame, count / total) for frame, count in leaves.most_common(top)] if total else []


def measure(case: Case, url: str, lane_url: str, authorization: str, args: argparse.Namespace, pid: int | None, data: Path) -> Measured:
    measured = Measured(case)
    load = start_load(case, url, authorization) if case.load else None
    profiler = None
    try:
        if load is not None:
            time.sleep(args.warm_up_s)
            if args.py_spy and pid is not None:
                profiler = py_spy_record(pid, args.duration_s, data / f"py-spy-{case.load}-{case.addresses}.txt")
        cpu, (running, waiting), wall = cpu_seconds(pid), schedstat(pid), time.perf_counter()
        probe(url, lane_url if case.via == "lane" else "/api/v1/stop", authorization, args.stops, args.duration_s, measured)
        wall = time.perf_counter() - wall
        measured.server_cpu = (cpu_seconds(pid) - cpu) / wall
        now_running, now_waiting = schedstat(pid)
        measured.loop_on_cpu, measured.loop_waiting = (now_running - running) / wall, (now_waiting - waiting) / wall
    finally:
        if load is not None:
            stop_load(load, measured)
        if profiler is not None:
            profiler.wait(timeout=args.duration_s + 60)
    return measured


def short(route: str) -> str:
    method, path = route.split(" ", 1)
    return f"{method} {path.removeprefix('/api/v1/')}"


def summary(measured: Measured) -> dict:
    from bench.bench_console import percentile  # noqa: PLC0415

    seconds = [s for s, _ in measured.stops]
    kept = [s for s, new in measured.stops if not new]
    fresh = [s for s, new in measured.stops if new]
    five = sum(count for (_, outcome), count in measured.statuses.items() if outcome.startswith("5"))
    login_429 = measured.statuses.get((LOGIN, "429"), 0)
    others = [
        f"{short(route)} {outcome}: {count}"
        for (route, outcome), count in sorted(measured.statuses.items())
        if not outcome.startswith("5") and (route, outcome) != (LOGIN, "429")
    ]
    stop_failures = sum(
        count
        for (route, outcome), count in measured.statuses.items()
        if route.startswith("POST") and route.endswith("/stop") and outcome != "200"
    )
    return dict(
        p50=percentile(seconds, 0.5) * 1000,
        p99=percentile(seconds, 0.99) * 1000,
        max=max(seconds) * 1000,
        latched_p50=percentile(measured.latched_after, 0.5) * 1000,
        latched_p99=percentile(measured.latched_after, 0.99) * 1000,
        p99_kept=percentile(kept, 0.99) * 1000,
        p99_new=percentile(fresh, 0.99) * 1000,
        five=five,
        login_429=login_429,
        others=others,
        stop_failures=stop_failures,
        rate=measured.load_requests / measured.load_seconds if measured.load_seconds else 0.0,
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--stops", type=int, default=200, help="STOPs per case (default 200)")
    parser.add_argument("--duration-s", type=float, default=30.0, help="over how long the STOPs of a case are spread")
    parser.add_argument("--warm-up-s", type=float, default=2.0, help="load before the first STOP of a case")
    parser.add_argument("--flood-clients", type=int, default=60)
    parser.add_argument("--readers", type=int, default=50)
    parser.add_argument("--py-spy", action="store_true", help="profile the server during each loaded case")
    parser.add_argument("--only", action="append", help="run only the cases whose name contains this (repeatable)")
    parser.add_argument(
        "--via",
        choices=["lane", "api", "both"],
        default="both",
        help="send STOP to its own port, to POST /api/v1/stop, or measure both (default)",
    )
    parser.add_argument("--load", choices=["reads", "flood"], help=argparse.SUPPRESS)  # the load process
    parser.add_argument("--url", help=argparse.SUPPRESS)
    parser.add_argument("--clients", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--addresses", type=int, default=1, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.load:
        run_load(args)
        return 0

    from bench.bench_console import NODELAY, served_process  # noqa: PLC0415
    from tests.server.console import Console  # noqa: PLC0415

    loads = [
        Case("idle"),
        Case(f"reads, {args.readers} clients", "reads", args.readers),
        Case(f"login flood, {args.flood_clients} clients, 1 address", "flood", args.flood_clients, 1),
        Case(f"login flood, {args.flood_clients} clients, {args.flood_clients} addresses", "flood", args.flood_clients, args.flood_clients),
    ]
    if args.only:
        loads = [case for case in loads if case.name == "idle" or any(word in case.name for word in args.only)]
    vias = ["lane", "api"] if args.via == "both" else [args.via]
    cases = [
        Case(f"{case.name}, STOP {'port' if via == 'lane' else 'via /api/v1/stop'}", case.load, case.clients, case.addresses, via)
        for via in vias
        for case in loads
    ]
    data = Path(tempfile.mkdtemp(prefix="bench-stop-"))
    results = []
    with (
        served_process(data / "data") as (url, announcements),
        httpx.Client(base_url=url, timeout=60.0, transport=httpx.HTTPTransport(socket_options=NODELAY)) as setup,
    ):
        running = Console(setup, announcements)  # the first admin: one-time password, then changed
        running.solved_run()  # so that /runs lists a run
        authorization = running.admin["Authorization"]
        pid = server_pid(data / "data")
        lane_url = setup.get("/api/v1/stop/lane").json()["url"]
        for case in cases:
            print(f"{case.name} ...", file=sys.stderr, flush=True)
            results.append(measure(case, url, lane_url, authorization, args, pid, data))

    failures = []
    print(
        f"STOP: {args.stops} per case over ~{args.duration_s:g} s; `softgrasp serve` default settings "
        "(Argon2id m=64 MiB, t=3); load in its own process under nice 10; 2 cores shared\n"
    )
    print(
        "| load | stops | p50 ms | p99 ms | max ms | p99 kept-alive / new conn. ms | latched after p50 / p99 ms | "
        "5xx | login 429 | other statuses | load req/s | server CPU | event loop on CPU / waiting for CPU |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|")
    for measured in results:
        row = summary(measured)
        print(
            f"| {measured.case.name} | {len(measured.stops)} | {row['p50']:.1f} | {row['p99']:.1f} | {row['max']:.1f} | "
            f"{row['p99_kept']:.1f} / {row['p99_new']:.1f} | {row['latched_p50']:.1f} / {row['latched_p99']:.1f} | {row['five']} | {row['login_429']} | "
            f"{', '.join(row['others'])} | {row['rate']:.0f} | {measured.server_cpu:.0%} | "
            f"{measured.loop_on_cpu:.0%} / {measured.loop_waiting:.0%} |"
        )
        if measured.case.load and measured.case.via == "lane" and row["p99"] > STOP_GOAL_P99_MS:
            failures.append(f"{measured.case.name}: STOP p99 {row['p99']:.1f} ms > {STOP_GOAL_P99_MS:g} ms")
        if row["five"]:
            failures.append(f"{measured.case.name}: {row['five']} responses of 5xx")
        if row["stop_failures"]:
            failures.append(f"{measured.case.name}: {row['stop_failures']} STOPs not answered 200 (latch durable)")
    print(
        "\nclear (untimed by the goal) p50 ms: "
        + ", ".join(f"{m.case.name}: {sorted(m.clear_ms)[len(m.clear_ms) // 2]:.1f}" for m in results)
    )
    for measured in results:
        for refusal, times in measured.refusals.items():
            print(f"{measured.case.name}: {times} x {refusal}")
    if args.py_spy:
        for measured in results:
            collapsed = data / f"py-spy-{measured.case.load}-{measured.case.addresses}.txt"
            if measured.case.load and collapsed.exists():
                print(f"\npy-spy, {measured.case.name} ({collapsed}), innermost frames by share of samples:")
                for frame, share in busiest_frames(collapsed):
                    print(f"  {share:6.1%}  {frame}")
    for failure in failures:
        print(f"goal FAILED: {failure}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
