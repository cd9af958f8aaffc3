"""The wheel is the whole program: built from the checkout, installed in a fresh virtual environment, it
solves a bundled example and serves the console, its static files, examples and migrations all read from
the installed package data.

Nothing is downloaded. The wheel is built without build isolation (the project environment's setuptools);
the fresh environment has no pip and no site packages, gets the wheel from this environment's pip
(`pip --python`, no index, no dependencies) and only then a `.pth` file that lends it this environment's
site-packages for the dependencies. That folder holds no copy of softgrasp (the editable install is a
finder that only its own `.pth` file installs, and a `.pth` line adds a folder without reading the `.pth`
files in it), and every command runs in a temporary folder outside the checkout, so `app`, `solver` and
`hardware` can only come from the wheel: a test asserts it.
"""

from __future__ import annotations

import json
import os
import queue
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import sysconfig
import threading
import time
import urllib.error
import urllib.request
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest

from app.results import parse_result
from app.server.migrate import head_revision

ROOT = Path(__file__).resolve().parents[1]
# What the build reads: the metadata, the README it names and the folders pyproject.toml maps into packages.
BUILD_INPUTS = ("pyproject.toml", "README.md", "app", "solver", "hardware", "static", "examples")
DISTRIBUTION_PACKAGES = ("app", "solver", "hardware")
# Checkout folder → where it lands in the wheel ([tool.setuptools.package-dir]).
MAPPED_FOLDERS = {"static": "app/static", "examples": "app/examples"}
FAST_EXAMPLE = "fixed_contacts"  # 2D, about 2 s with the interpreter's start-up
COMMAND_TIMEOUT_S = 60.0
SERVE_START_TIMEOUT_S = 30.0
SERVE_STOP_TIMEOUT_S = 15.0
CONSOLE_URL = re.compile(r"softgrasp console: (http://\S+?)/\s")


@dataclass(frozen=True)
class Installed:
    wheel: Path
    venv: Path
    work: Path  # the commands' working folder, outside the checkout

    @property
    def python(self) -> Path:
        return self.venv / "bin" / "python"

    @property
    def softgrasp(self) -> Path:
        return self.venv / "bin" / "softgrasp"


def run(command: list[str | Path], cwd: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    process = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S, check=False)
    assert process.returncode == 0, f"{' '.join(map(str, command))} exited {process.returncode}:\n{process.stdout}\n{process.stderr}"
    return process


def clean_environment(work: Path) -> dict[str, str]:
    """This process's environment without what would point Python or the server elsewhere."""
    kept = {name: value for name, value in os.environ.items() if not name.startswith(("PYTHON", "VIRTUAL_ENV", "SOFTGRASP_"))}
    return {**kept, "XDG_DATA_HOME": str(work / "xdg")}


def build_wheel(source: Path, dist: Path) -> Path:
    """The wheel of a copy of the build inputs (the checkout's own build/ and egg-info stay untouched)."""
    source.mkdir()
    for name in BUILD_INPUTS:
        origin = ROOT / name
        if origin.is_dir():
            shutil.copytree(origin, source / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(origin, source / name)
    pip_wheel = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "--disable-pip-version-check"]
    build = run([*pip_wheel, "--verbose", "-w", dist, source], cwd=source)
    # setuptools still packs a folder of modules that is missing from `packages`, with this warning (to become an error).
    assert "as data is deprecated" not in build.stdout + build.stderr, "a package is missing from [tool.setuptools] packages"
    (wheel,) = dist.glob("softgrasp-*.whl")
    return wheel


def dependency_folders() -> list[str]:
    paths = sysconfig.get_paths()
    return list(dict.fromkeys([paths["purelib"], paths["platlib"]]))


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Installed:
    base = tmp_path_factory.mktemp("packaging")
    wheel = build_wheel(base / "source", base / "dist")
    venv = base / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", venv], cwd=base)
    pip_install = [sys.executable, "-m", "pip", "--python", venv / "bin" / "python", "install", "--no-deps", "--no-index"]
    # Before the .pth below: with this environment's site-packages visible, pip would see the editable
    # softgrasp of the same version as already installed.
    run([*pip_install, "--disable-pip-version-check", "-q", wheel], cwd=base)
    (site_packages,) = (venv / "lib").glob("python*/site-packages")
    (site_packages / "softgrasp_test_dependencies.pth").write_text("".join(f"{folder}\n" for folder in dependency_folders()))
    work = base / "work"
    work.mkdir()
    return Installed(wheel, venv, work)


def test_the_wheel_holds_every_module_and_bundled_file_and_no_other_top_level_package(installed):
    names = set(zipfile.ZipFile(installed.wheel).namelist())
    expected = {path.relative_to(ROOT).as_posix() for package in DISTRIBUTION_PACKAGES for path in (ROOT / package).rglob("*.py")}
    expected |= {"app/server/migrations/script.py.mako", "hardware/adept/softgrasp.v2"}
    expected |= {path.relative_to(ROOT).as_posix() for path in (ROOT / "hardware").rglob("*.toml")}
    for folder, packaged in MAPPED_FOLDERS.items():
        expected |= {f"{packaged}/{path.name}" for path in (ROOT / folder).iterdir() if path.is_file() and not path.name.startswith(".")}
    missing = sorted(expected - names)
    assert not missing, f"not in the wheel (a package missing from [tool.setuptools] packages, or from package-data?): {missing}"
    top_level = {name.split("/")[0] for name in names}
    assert {name for name in top_level if not name.endswith(".dist-info")} == set(DISTRIBUTION_PACKAGES)


def test_the_installed_code_and_package_data_are_the_wheels(installed):
    probe = (
        "import json, app, solver, hardware\n"
        "from app import resources\n"
        "print(json.dumps({'modules': [app.__file__, solver.__file__, hardware.__file__], 'data': [str(resources.static_root()),"
        " str(resources.examples_root()), str(resources.migrations_root()), str(resources.bundled_example('resist_convex'))]}))\n"
    )
    found = json.loads(run([installed.python, "-c", probe], cwd=installed.work, env=clean_environment(installed.work)).stdout)
    site_packages = next((installed.venv / "lib").glob("python*/site-packages")).resolve()
    for path in found["modules"] + found["data"]:
        assert Path(path).resolve().is_relative_to(site_packages), f"{path} is not from the wheel's install in {site_packages}"
    static, examples, migrations, example = map(Path, found["data"])
    assert (static / "index.html").read_bytes() == (ROOT / "static" / "index.html").read_bytes()
    assert sorted(path.name for path in examples.glob("*.json")) == sorted(path.name for path in (ROOT / "examples").glob("*.json"))
    assert (migrations / "env.py").is_file() and example.is_file()


def test_softgrasp_solve_of_a_bundled_example_from_the_wheel(installed):
    find_example = f"from app.resources import bundled_example; print(bundled_example({FAST_EXAMPLE!r}))"
    environment = clean_environment(installed.work)
    example = run([installed.python, "-c", find_example], cwd=installed.work, env=environment).stdout.strip()
    output = installed.work / "out.json"
    process = run([installed.softgrasp, "solve", example, "-o", output], cwd=installed.work, env=environment)
    assert f"result written to {output}" in process.stdout
    result = parse_result(output.read_text())
    assert result.name == FAST_EXAMPLE


def read_lines(stream, lines: queue.Queue[str]) -> None:
    for line in stream:
        lines.put(line)


def console_url(server: subprocess.Popen[str], lines: queue.Queue[str]) -> str:
    """The console's URL, from the line `serve` prints once it is listening."""
    deadline = time.monotonic() + SERVE_START_TIMEOUT_S
    seen = []
    while time.monotonic() < deadline and server.poll() is None:
        try:
            line = lines.get(timeout=0.2)
        except queue.Empty:
            continue
        seen.append(line)
        if match := CONSOLE_URL.search(line):
            return match.group(1)
    raise AssertionError(f"softgrasp serve announced no console (exit code {server.poll()}); it printed:\n{''.join(seen)}")


def get(url: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=10) as response:
            return response.status, response.read()
    except urllib.error.HTTPError as error:
        return error.code, error.read()


def test_softgrasp_serve_from_the_wheel_answers_its_api_and_its_console(installed):
    data = installed.work / "server"
    command = [installed.softgrasp, "serve", "--port", "0", "--data", data, "--no-viewer"]
    server = subprocess.Popen(
        command, cwd=installed.work, env=clean_environment(installed.work), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=read_lines, args=(server.stdout, lines), daemon=True).start()
    try:
        url = console_url(server, lines)
        status, body = get(f"{url}/api/v1/openapi.json")
        assert status == 200 and json.loads(body)["info"]["title"]
        assert get(f"{url}/") == (200, (ROOT / "static" / "index.html").read_bytes())
        assert get(f"{url}/console.js") == (200, (ROOT / "static" / "console.js").read_bytes())
        # The console folder is a package (static/__init__.py): its Python files are not served.
        assert get(f"{url}/__init__.py")[0] == 404 and get(f"{url}/__pycache__/")[0] == 404
    finally:
        server.terminate()
        try:
            server.wait(timeout=SERVE_STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
    # uvicorn re-raises the signal after its graceful shutdown
    assert server.returncode in (0, -signal.SIGTERM), f"softgrasp serve exited {server.returncode} on SIGTERM"
    with sqlite3.connect(data / "softgrasp.sqlite3") as store:
        revision = store.execute("SELECT version_num FROM alembic_version").fetchone()[0]
        scenarios = sorted(name for (name,) in store.execute("SELECT name FROM scenarios"))
    assert revision == head_revision()
    assert scenarios == sorted(path.stem for path in (ROOT / "examples").glob("*.json"))
