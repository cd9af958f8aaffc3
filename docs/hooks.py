"""MkDocs hooks: the reference pages generated from the code at build time.

- **Python API**: one page per public module of `solver`, `app` and `hardware`, found by walking the
  packages (a module added, moved or removed changes the pages and the navigation by itself); each page is
  a mkdocstrings `::: module` directive. The navigation entry `Python API` is expanded in `on_config`.
- **CLI**: `reference/cli.md` holds the marker `<!-- generated: cli -->`; it is replaced by the `--help`
  of every command and subcommand of the real parser. The parser is the one `app.cli.main` builds: each
  call of `argparse.ArgumentParser.parse_args` is intercepted, so no argument list is written twice
  (`softgrasp emulate ...` and `softgrasp rig ...` are parsed by their own parsers, found the same way).
- **OpenAPI**: `reference/openapi.json` is `app.openapi()` of the console's FastAPI app
  (`app.server.main.create_app`, never started), and `<!-- generated: openapi -->` in
  `reference/http-api.md` becomes the list of its operations and schemas.
- **Scenario and result JSON Schemas**: `reference/scenario.schema.json` from `app.scenario.scenario_json_schema`,
  `reference/result.schema.json` from `app.results.result_json_schema`.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import json
import os
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import re

from markdown import Extension
from markdown.preprocessors import Preprocessor
from mkdocs.plugins import event_priority
from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

API_PACKAGES = ("solver", "app", "hardware")
API_SKIPPED = ("app.server.migrations",)  # Alembic revisions: not an API
API_DIR = "reference/python"
API_NAV_TITLE = "Python API"
CLI_PAGE, CLI_MARKER = "reference/cli.md", "<!-- generated: cli -->"
HTTP_PAGE, HTTP_MARKER = "reference/http-api.md", "<!-- generated: openapi -->"
PYTHON_INDEX_MARKER = "<!-- generated: modules -->"
OPENAPI_FILE = "reference/openapi.json"
SCENARIO_SCHEMA_FILE = "reference/scenario.schema.json"
RESULT_SCHEMA_FILE = "reference/result.schema.json"
HELP_COLUMNS = "80"  # argparse wraps at COLUMNS − 2: the width of a code block in the page


# ---------------------------------------------------------------- Python API


@dataclass(frozen=True)
class Module:
    name: str  # dotted, e.g. solver.contact.solid
    path: Path
    summary: str  # first line of the module docstring

    @property
    def package(self) -> str:
        return self.name.rpartition(".")[0]

    @property
    def page(self) -> str:
        return f"{API_DIR}/{self.name}.md"


def docstring(path: Path) -> str:
    return ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""


def api_modules() -> list[Module]:
    """Every public module of the API packages, package by package (packages in walk order, modules sorted)."""
    modules = []
    for package in API_PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            if path.name == "__init__.py" or any(part.startswith("_") for part in parts):
                continue
            if not all((ROOT.joinpath(*parts[:depth]) / "__init__.py").exists() for depth in range(1, len(parts))):
                continue  # not inside a regular package
            name = ".".join(parts)
            if any(name == skipped or name.startswith(skipped + ".") for skipped in API_SKIPPED):
                continue
            modules.append(Module(name, path, docstring(path).split("\n", 1)[0].strip()))
    return sorted(modules, key=lambda module: (API_PACKAGES.index(module.name.split(".")[0]), module.package, module.name))


def packages(modules: list[Module]) -> dict[str, list[Module]]:
    grouped: dict[str, list[Module]] = {}
    for module in modules:
        grouped.setdefault(module.package, []).append(module)
    return grouped


def api_nav(modules: list[Module]) -> list[Any]:
    return [
        {"Overview": f"{API_DIR}/index.md"},
        *({package: [{module.name: module.page} for module in members]} for package, members in packages(modules).items()),
    ]


def api_page(module: Module) -> str:
    source = module.path.relative_to(ROOT).as_posix()
    return f"# `{module.name}`\n\nSource: `{source}`\n\n::: {module.name}\n"


def api_index(modules: list[Module]) -> str:
    lines = []
    for package, members in packages(modules).items():
        init = ROOT.joinpath(*package.split(".")) / "__init__.py"
        summary = docstring(init).split("\n\n", 1)[0].replace("\n", " ") if init.exists() else ""
        lines += [f"### `{package}`", "", *([summary, ""] if summary else []), "| module | what it is |", "|---|---|"]
        lines += [f"| [`{m.name}`]({m.name}.md) | {table_cell(m.summary)} |" for m in members]
        lines.append("")
    return "\n".join(lines)


def expand_nav(nav: list[Any], modules: list[Module]) -> bool:
    """Replace the value of the nav entry titled `Python API` (wherever it is) with the generated pages."""
    for entry in nav:
        if isinstance(entry, dict):
            for title, value in entry.items():
                if title == API_NAV_TITLE:
                    entry[title] = api_nav(modules)
                    return True
                if isinstance(value, list) and expand_nav(value, modules):
                    return True
    return False


# ---------------------------------------------------------------- CLI


class _Parsed(Exception):
    def __init__(self, parser: argparse.ArgumentParser) -> None:
        super().__init__(parser.prog)
        self.parser = parser


def cli_parser(argv: list[str]) -> argparse.ArgumentParser:
    """The parser `softgrasp ARGV...` hands its arguments to, caught at its `parse_args`."""
    from app.cli import main

    def intercept(self: argparse.ArgumentParser, *args: Any, **kwargs: Any) -> argparse.Namespace:
        raise _Parsed(self)

    original = argparse.ArgumentParser.parse_args
    argparse.ArgumentParser.parse_args = intercept  # type: ignore[method-assign]
    try:
        main(list(argv))
    except _Parsed as parsed:
        return parsed.parser
    finally:
        argparse.ArgumentParser.parse_args = original  # type: ignore[method-assign]
    raise RuntimeError(f"softgrasp {' '.join(argv)} parsed no arguments")


def subcommands(parser: argparse.ArgumentParser) -> list[tuple[str, str, argparse.ArgumentParser]]:
    """(name, help, parser) of each subcommand, in the order they were added."""
    found = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {choice.dest: choice.help or "" for choice in action._choices_actions}
            found += [(name, helps.get(name, ""), sub) for name, sub in action.choices.items()]
    return found


@dataclass(frozen=True)
class Command:
    words: tuple[str, ...]  # ("softgrasp", "user", "add")
    help: str
    parser: argparse.ArgumentParser

    @property
    def name(self) -> str:
        return " ".join(self.words)


def cli_commands() -> list[Command]:
    """`softgrasp` and every subcommand, depth first; a subcommand whose arguments `app.cli.main`
    hands to another parser (emulate, rig) is documented with that parser."""
    top = cli_parser([])
    commands = [Command(("softgrasp",), top.description or "", top)]

    def walk(words: tuple[str, ...], parser: argparse.ArgumentParser) -> None:
        for name, help_text, sub in subcommands(parser):
            if len(words) == 1:
                owner = cli_parser([name])
                sub = owner if owner.prog != top.prog else sub
            commands.append(Command((*words, name), help_text, sub))
            walk((*words, name), sub)

    walk(("softgrasp",), top)
    return commands


@contextlib.contextmanager
def help_width() -> Iterator[None]:
    saved = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = HELP_COLUMNS
    try:
        yield
    finally:
        if saved is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = saved


def cli_reference() -> str:
    commands = cli_commands()
    lines = ["| command | what it does |", "|---|---|"]
    lines += [f"| [`{c.name}`](#{anchor(c.name)}) | {table_cell(c.help or c.parser.description or '')} |" for c in commands]
    lines.append("")
    with help_width():
        for command in commands:
            level = "##" if len(command.words) <= 2 else "###"
            lines += [f"{level} `{command.name}` {{#{anchor(command.name)}}}", ""]
            if command.help and command.help != command.parser.description:
                sentence = command.help[0].upper() + command.help[1:]
                lines += [sentence if sentence.endswith((".", ")")) else sentence + ".", ""]
            lines += ["```text", command.parser.format_help().rstrip(), "```", ""]
    return "\n".join(lines)


def anchor(text: str) -> str:
    return "".join(ch if ch.isalnum() else "-" for ch in text.lower()).strip("-")


# ---------------------------------------------------------------- OpenAPI


def openapi_document() -> dict[str, Any]:
    from app.server.main import create_app
    from app.server.settings import ServerSettings

    with tempfile.TemporaryDirectory(prefix="softgrasp-docs-") as data:
        app = create_app(ServerSettings(data_dir=Path(data)), announce=lambda message: None)
        return json.loads(json.dumps(app.openapi()))


def scenario_schema() -> dict[str, Any]:
    from app.scenario import scenario_json_schema

    document, definitions = scenario_json_schema()
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "softgrasp scenario document",
        **document,
        "$defs": definitions,
    }


def result_schema() -> dict[str, Any]:
    from app.results import result_json_schema

    document, definitions = result_json_schema()
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "softgrasp result document",
        **document,
        "$defs": definitions,
    }


def table_cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|").replace("<", "&lt;")


def schema_type(schema: dict[str, Any]) -> str:
    if "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[-1]
        return f"[{name}](#schema-{anchor(name)})"
    if "const" in schema:
        return f"`{json.dumps(schema['const'])}`"
    if "enum" in schema:
        return " \\| ".join(f"`{json.dumps(value)}`" for value in schema["enum"])
    for key in ("anyOf", "oneOf", "allOf"):
        if key in schema:
            return " or ".join(schema_type(option) for option in schema[key])
    kind = schema.get("type", "any")
    if isinstance(kind, list):
        return " or ".join(kind)
    if kind == "array":
        items = schema.get("items")
        return f"array of {schema_type(items)}" if isinstance(items, dict) else "array"
    if kind == "object" and isinstance(schema.get("additionalProperties"), dict):
        return f"object of {schema_type(schema['additionalProperties'])}"
    return str(kind)


def constraints(schema: dict[str, Any]) -> str:
    keys = (
        "minimum",
        "exclusiveMinimum",
        "maximum",
        "exclusiveMaximum",
        "minLength",
        "maxLength",
        "minItems",
        "maxItems",
        "pattern",
        "format",
        "default",
    )
    return ", ".join(f"{key} `{json.dumps(schema[key], ensure_ascii=False)}`" for key in keys if key in schema)


def http_reference(document: dict[str, Any]) -> str:
    lines: list[str] = []
    by_tag: dict[str, list[tuple[str, str, dict[str, Any]]]] = {}
    for path, operations in document.get("paths", {}).items():
        for method, operation in operations.items():
            by_tag.setdefault((operation.get("tags") or ["other"])[0], []).append((method, path, operation))
    operation_count = sum(len(operations) for operations in by_tag.values())
    lines += [
        f"{operation_count} operations on {len(document.get('paths', {}))} paths, "
        f"{len(document.get('components', {}).get('schemas', {}))} schemas (OpenAPI {document.get('openapi', '?')}, "
        f"API version {document.get('info', {}).get('version', '?')}).",
        "",
        "| method | path | summary |",
        "|---|---|---|",
    ]
    for operations in by_tag.values():
        for method, path, operation in operations:
            lines.append(
                f"| `{method.upper()}` | [`{path}`](#{anchor(operation.get('operationId', method + path))}) | {table_cell(operation.get('summary', ''))} |"
            )
    lines.append("")
    for tag, operations in by_tag.items():
        lines += [f"## {tag}", ""]
        for method, path, operation in operations:
            lines += [f"### `{method.upper()} {path}` {{#{anchor(operation.get('operationId', method + path))}}}", ""]
            if operation.get("summary"):
                lines += [f"**{operation['summary']}**", ""]
            if operation.get("description"):
                lines += [operation["description"].strip(), ""]
            security = operation.get("security")
            if security is not None:
                schemes = sorted({name for requirement in security for name in requirement})
                optional = any(not requirement for requirement in security)
                lines += [f"Authentication: {', '.join(schemes) or 'none'}{' (optional)' if optional and schemes else ''}.", ""]
            parameters = operation.get("parameters", [])
            if parameters:
                lines += ["| parameter | in | required | type | notes |", "|---|---|---|---|---|"]
                for parameter in parameters:
                    schema = parameter.get("schema", {})
                    notes = "; ".join(part for part in (table_cell(parameter.get("description", "")), constraints(schema)) if part)
                    lines.append(
                        f"| `{parameter['name']}` | {parameter['in']} | {'yes' if parameter.get('required') else 'no'} | "
                        f"{schema_type(schema)} | {table_cell(notes)} |"
                    )
                lines.append("")
            body = operation.get("requestBody")
            if body:
                contents = ", ".join(
                    f"`{content_type}`: {schema_type(media.get('schema', {}))}" for content_type, media in body.get("content", {}).items()
                )
                lines += [f"Request body{' (required)' if body.get('required') else ''}: {contents}.", ""]
            lines += ["| response | description | body |", "|---|---|---|"]
            for code, response in operation.get("responses", {}).items():
                bodies = ", ".join(
                    schema_type(media.get("schema", {})) for media in response.get("content", {}).values() if media.get("schema")
                )
                lines.append(f"| {code} | {table_cell(response.get('description', ''))} | {bodies} |")
            lines.append("")
    lines += ["## Schemas", ""]
    for name, schema in document.get("components", {}).get("schemas", {}).items():
        lines += [f"### {name} {{#schema-{anchor(name)}}}", ""]
        if schema.get("description"):
            lines += [table_cell(schema["description"]), ""]
        properties = schema.get("properties")
        if properties:
            required = set(schema.get("required", []))
            lines += ["| field | type | required | notes |", "|---|---|---|---|"]
            for field, spec in properties.items():
                notes = "; ".join(part for part in (table_cell(spec.get("description", "")), constraints(spec)) if part)
                lines.append(f"| `{field}` | {schema_type(spec)} | {'yes' if field in required else 'no'} | {table_cell(notes)} |")
            lines.append("")
        elif "enum" in schema or "anyOf" in schema or "oneOf" in schema:
            lines += [f"One of: {schema_type({k: v for k, v in schema.items() if k in ('enum', 'anyOf', 'oneOf')})}.", ""]
    return "\n".join(lines)


# ---------------------------------------------------------------- docstrings

LIST_ITEM = re.compile(r"^\s*(?:[-*+]|\d+\.)\s+\S")
FENCE = re.compile(r"^\s*(```|~~~)")


class BreaklessLists(Preprocessor):
    """A list may follow a paragraph line directly, as the project's plain-prose docstrings write them
    ("Two strategies:" then "- ..."); Markdown needs a blank line there, so one is inserted. Fenced code
    is left alone."""

    def run(self, lines: list[str]) -> list[str]:
        out: list[str] = []
        fenced = False
        for line in lines:
            if FENCE.match(line):
                fenced = not fenced
            elif (
                not fenced
                and LIST_ITEM.match(line)
                and out
                and out[-1].strip()
                and not LIST_ITEM.match(out[-1])
                and not out[-1].startswith((" ", "\t", "|", "#"))
            ):
                out.append("")
            out.append(line)
        return out


class BreaklessListsExtension(Extension):
    def extendMarkdown(self, md: Any) -> None:  # noqa: N802 (Markdown's API)
        md.preprocessors.register(BreaklessLists(md), "breakless_lists", 27)


# ---------------------------------------------------------------- hooks


_state: dict[str, Any] = {}


@event_priority(100)  # before mkdocstrings reads the Markdown extensions
def on_config(config: Any) -> Any:
    config.markdown_extensions.append(BreaklessListsExtension())
    modules = api_modules()
    _state["modules"] = modules
    if config.nav is not None and not expand_nav(config.nav, modules):
        raise ValueError(f"mkdocs.yml: no nav entry titled {API_NAV_TITLE!r} to expand")
    return config


def on_files(files: Files, config: Any) -> Files:
    for module in _state["modules"]:
        files.append(File.generated(config, module.page, content=api_page(module)))
    document = openapi_document()
    _state["openapi"] = document
    files.append(File.generated(config, OPENAPI_FILE, content=json.dumps(document, indent=1, ensure_ascii=False) + "\n"))
    files.append(File.generated(config, SCENARIO_SCHEMA_FILE, content=json.dumps(scenario_schema(), indent=1, ensure_ascii=False) + "\n"))
    files.append(File.generated(config, RESULT_SCHEMA_FILE, content=json.dumps(result_schema(), indent=1, ensure_ascii=False) + "\n"))
    return files


def on_page_markdown(markdown: str, page: Any, config: Any, files: Files) -> str:
    source = page.file.src_uri
    if source == CLI_PAGE:
        return replace_marker(markdown, CLI_MARKER, cli_reference(), source)
    if source == HTTP_PAGE:
        return replace_marker(markdown, HTTP_MARKER, http_reference(_state["openapi"]), source)
    if source == f"{API_DIR}/index.md":
        return replace_marker(markdown, PYTHON_INDEX_MARKER, api_index(_state["modules"]), source)
    return markdown


def replace_marker(markdown: str, marker: str, content: str, source: str) -> str:
    if marker not in markdown:
        raise ValueError(f"{source}: the marker {marker} is missing")
    return markdown.replace(marker, content)
