"""The console's layering: routes map requests to the services' rules and import no other route module;
the rules know nothing of HTTP (no FastAPI, no routes, no request dependencies)."""

from __future__ import annotations

import ast
from pathlib import Path

SERVER = Path(__file__).resolve().parents[2] / "app" / "server"


def imported_modules(path: Path) -> set[str]:
    modules = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            modules.add(node.module)
            modules.update(f"{node.module}.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Import):
            modules.update(alias.name for alias in node.names)
    return modules


def test_no_route_module_imports_another():
    routes = {f"app.server.routes.{path.stem}" for path in (SERVER / "routes").glob("*.py")} - {
        "app.server.routes.__init__",
        "app.server.routes.common",
    }
    for path in (SERVER / "routes").glob("*.py"):
        assert not imported_modules(path) & routes, f"{path.name} imports another route module"


def test_the_rules_know_nothing_of_http():
    for path in (SERVER / "services").glob("*.py"):
        http = {m for m in imported_modules(path) if m.split(".")[0] == "fastapi" or m.startswith(("app.server.routes", "app.server.deps"))}
        assert not http, f"services/{path.name} imports {sorted(http)}"
