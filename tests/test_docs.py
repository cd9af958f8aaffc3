"""The documentation site (mkdocs.yml, docs/): it builds with --strict, every page of its navigation is
built, and the references generated at build time match the code they are generated from.

The expectations are computed here independently of `docs/hooks.py` (the generator): the modules from
the file tree, the commands from the parsers `app.cli.main` really uses, the OpenAPI document from the
FastAPI app.
"""

from __future__ import annotations

import argparse
import html
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
BUILD_TIMEOUT_S = 180.0
API_PACKAGES = ("solver", "app", "hardware")


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    build = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=BUILD_TIMEOUT_S,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert build.returncode == 0, f"mkdocs build --strict failed:\n{build.stdout[-3000:]}\n{build.stderr[-6000:]}"
    assert "WARNING" not in build.stderr, build.stderr
    return out


def page_text(path: Path) -> str:
    """The visible text of a built page (tags dropped, entities decoded)."""
    return html.unescape(re.sub(r"<[^>]+>", "", path.read_text(encoding="utf-8")))


def nav_files(entries) -> list[str]:
    files = []
    for entry in entries:
        value = next(iter(entry.values())) if isinstance(entry, dict) else entry
        files += nav_files(value) if isinstance(value, list) else [value]
    return files


def built(site: Path, source: str) -> Path:
    return site / Path(source).with_suffix(".html")  # use_directory_urls: false


def test_every_page_of_the_navigation_is_built(site):
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))
    pages = nav_files(config["nav"])
    assert len(pages) >= 30 and all(page.endswith(".md") for page in pages)
    for page in pages:
        assert (ROOT / "docs" / page).is_file(), f"{page} is in the navigation but not in docs/"
        output = built(site, page)
        assert output.is_file(), f"{page} was not built"
        assert re.search(r"<h1[^>]*>", output.read_text(encoding="utf-8")), f"{page} has no title"


def public_modules() -> list[str]:
    names = []
    for package in API_PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            if path.name == "__init__.py" or "migrations" in parts or any(part.startswith("_") for part in parts):
                continue
            if all((ROOT.joinpath(*parts[:depth]) / "__init__.py").exists() for depth in range(1, len(parts))):
                names.append(".".join(parts))
    return sorted(names)


def test_every_public_module_has_a_rendered_api_page_in_the_navigation(site):
    modules = public_modules()
    assert {"solver.reduced", "solver.contact.planar", "solver.pickup", "app.cli", "app.server.main"} <= set(modules)
    navigation = (site / "index.html").read_text(encoding="utf-8")
    for name in modules:
        page = site / "reference" / "python" / f"{name}.html"
        assert page.is_file(), f"no API page for {name}"
        assert 'class="doc doc-object' in page.read_text(encoding="utf-8"), f"mkdocstrings rendered nothing for {name}"
        assert f'href="reference/python/{name}.html"' in navigation, f"{name} is not in the navigation"
    assert "ContactReduction" in page_text(site / "reference" / "python" / "solver.reduced.html")


class _Parsed(Exception):
    def __init__(self, parser: argparse.ArgumentParser) -> None:
        super().__init__(parser.prog)
        self.parser = parser


def parser_for(argv: list[str], monkeypatch) -> argparse.ArgumentParser:
    """The parser `app.cli.main(argv)` parses its arguments with (caught at parse_args, so nothing runs)."""
    from app.cli import main

    def caught(self, *args, **kwargs):
        raise _Parsed(self)

    with monkeypatch.context() as patch:
        patch.setattr(argparse.ArgumentParser, "parse_args", caught)
        with pytest.raises(_Parsed) as parsed:
            main(argv)
    return parsed.value.parser


def subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    found = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            found.update(action.choices)
    return found


def real_commands(monkeypatch) -> dict[str, argparse.ArgumentParser]:
    """'softgrasp ...' → the parser that really parses that command line, for every (sub)command."""
    top = parser_for([], monkeypatch)
    commands = {"softgrasp": top}

    def walk(words: list[str], parser: argparse.ArgumentParser) -> None:
        for name, sub in subparsers(parser).items():
            if len(words) == 1:  # emulate and rig hand their whole argument list to parsers of their own
                owner = parser_for([name], monkeypatch)
                sub = owner if owner.prog != top.prog else sub
            commands[" ".join([*words, name])] = sub
            walk([*words, name], sub)

    walk(["softgrasp"], top)
    return commands


def test_the_cli_reference_names_every_command_and_option_of_the_real_parser(site, monkeypatch):
    commands = real_commands(monkeypatch)
    assert {
        "softgrasp solve",
        "softgrasp serve",
        "softgrasp view",
        "softgrasp user add",
        "softgrasp rig check",
        "softgrasp emulate adept",
    } <= set(commands)
    page = built(site, "reference/cli.md")
    source, text = page.read_text(encoding="utf-8"), page_text(page)
    for name, parser in commands.items():
        anchor = name.replace(" ", "-")
        assert f'id="{anchor}"' in source, f"no section for {name}"
        assert f"usage: {parser.prog}" in text, f"no usage of {name}"
        options = [option for action in parser._actions for option in action.option_strings]
        options += [
            action.dest for action in parser._actions if not action.option_strings and not isinstance(action, argparse._SubParsersAction)
        ]
        section = text.split(f"usage: {parser.prog} ", 1)[1].split("usage: ", 1)[0]  # up to the next command's usage
        for option in options:
            assert option in section, f"{name}: {option} is missing from its reference"


def test_the_openapi_document_in_the_build_is_the_apps(site, tmp_path):
    from app.server.main import create_app
    from app.server.settings import ServerSettings

    app = create_app(ServerSettings(data_dir=tmp_path), announce=lambda message: None)
    expected = json.loads(json.dumps(app.openapi()))
    published = json.loads((site / "reference" / "openapi.json").read_text(encoding="utf-8"))
    assert published["paths"] == expected["paths"]
    assert published == expected
    listing = page_text(built(site, "reference/http-api.md"))
    for path, operations in expected["paths"].items():
        for method in operations:
            assert f"{method.upper()} {path}" in listing, f"{method.upper()} {path} is not listed"
    for schema in expected["components"]["schemas"]:
        assert re.search(rf"^{re.escape(schema)}¶?$", listing, re.MULTILINE), f"schema {schema} is not listed"


def test_the_json_schemas_in_the_build_are_the_models_and_the_format_page_links_them(site):
    from app.results import result_json_schema
    from app.scenario import scenario_json_schema

    for name, generate in (("scenario", scenario_json_schema), ("result", result_json_schema)):
        published = json.loads((site / "reference" / f"{name}.schema.json").read_text(encoding="utf-8"))
        document, definitions = generate()
        assert published["$defs"] == definitions and {key: published[key] for key in document} == document, name
    page = built(site, "reference/scenario-format.md").read_text(encoding="utf-8")
    assert 'href="scenario.schema.json"' in page and 'href="result.schema.json"' in page


def test_the_site_loads_nothing_from_outside(site):
    remote = re.compile(r"""<(?:script|link|img|iframe)\b[^>]*\b(?:src|href)=["'](?:https?:)?//""", re.IGNORECASE)
    pages = list(site.rglob("*.html"))
    assert pages
    for page in pages:
        found = remote.search(page.read_text(encoding="utf-8"))
        assert found is None, f"{page.relative_to(site)} loads {found.group(0)}"
    assert not list(site.rglob("*.woff*")), "no web fonts (theme.font: false)"


def test_the_readme_links_into_existing_pages_of_the_navigation():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(readme.splitlines()) < 150
    pages = set(nav_files(yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))["nav"]))
    links = re.findall(r"\]\((docs/[^)#]+)", readme)
    assert len(links) >= 10
    for link in links:
        assert (ROOT / link).is_file(), f"README links to {link}, which does not exist"
        if link.endswith(".md"):
            assert link.removeprefix("docs/") in pages, f"README links to {link}, which is not in the navigation"
