"""The files softgrasp ships beside its code, found through `importlib.resources`: the web console, the
bundled example scenarios and the schema migrations.

The checkout keeps the console in `static/` and the examples in `examples/`, at its top level; pyproject.toml
maps them into the `app` package as `app.static` and `app.examples`, so a wheel installs them as
`app/static/` and `app/examples/` and the editable install reads them where they are. The migrations are
`app/server/migrations/`. Each function answers a real directory or file: StaticFiles, Alembic and the
example loaders list and open files by path.
"""

from __future__ import annotations

import atexit
from contextlib import ExitStack
from functools import cache
from importlib.resources import as_file, files
from importlib.resources.abc import Traversable
from pathlib import Path

STATIC_PACKAGE = "app.static"
EXAMPLES_PACKAGE = "app.examples"
MIGRATIONS = ("app.server", "migrations")

# A package that is not on disk (a zip) is copied out by as_file; the copies live until the process exits.
# Installed by pip, or editable, every package is on disk and as_file answers the path itself.
_copies = ExitStack()
atexit.register(_copies.close)


def _on_disk(resource: Traversable) -> Path:
    return _copies.enter_context(as_file(resource))


@cache
def static_root() -> Path:
    """The web console's folder (`index.html`, `console.js`, `console.css`), served at `/`."""
    return _on_disk(files(STATIC_PACKAGE))


@cache
def examples_root() -> Path:
    """The bundled example scenarios' folder, one `<name>.json` each."""
    return _on_disk(files(EXAMPLES_PACKAGE))


def bundled_example(name: str) -> Path:
    """The bundled example scenario `name` (the file name without `.json`, e.g. `resist_convex`)."""
    path = examples_root() / f"{name}.json"
    if not path.is_file():
        bundled = ", ".join(sorted(example.stem for example in examples_root().glob("*.json")))
        raise FileNotFoundError(f"no bundled example {name!r} (bundled: {bundled})")
    return path


@cache
def migrations_root() -> Path:
    """Alembic's script folder (`env.py`, `script.py.mako`, `versions/`)."""
    package, folder = MIGRATIONS
    return _on_disk(files(package) / folder)
