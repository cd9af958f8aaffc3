"""Where scenarios come from: the bundled examples, a directory of saved scenarios and files named on the
command line. Entries are labelled "example: name", "saved: name", "file: path"."""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

from app.scenario import Scenario, ScenarioError, load_scenario

log = logging.getLogger(__name__)

SAVE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


class ScenarioLibrary:
    """Lists and loads scenarios; saves into `saved_dir` (created on first save)."""

    def __init__(self, examples_dir: Path, saved_dir: Path, extra_files: tuple[Path, ...] = ()) -> None:
        self.examples_dir = examples_dir
        self.saved_dir = saved_dir
        self.extra_files = extra_files

    def entries(self) -> dict[str, Path]:
        """Label → path, examples first, then saved scenarios, then files named explicitly."""
        found: dict[str, Path] = {}
        for prefix, folder in (("example", self.examples_dir), ("saved", self.saved_dir)):
            if folder.is_dir():
                for path in sorted(folder.glob("*.json")):
                    found[f"{prefix}: {path.stem}"] = path
        for path in self.extra_files:
            found[f"file: {path}"] = path
        return found

    def load(self, label: str) -> Scenario:
        path = self.entries().get(label)
        if path is None:
            raise ScenarioError(f"no scenario labelled {label!r}")
        return load_scenario(path)

    def save(self, name: str, scenario: Scenario) -> str:
        """Write `scenario` as saved_dir/name.json; returns its label."""
        if not SAVE_NAME.fullmatch(name):
            raise ScenarioError(f"save name {name!r}: use 1-64 letters, digits, '_', '-' or '.', starting with a letter or digit")
        path = self.saved_dir / f"{name}.json"
        try:
            self.saved_dir.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(scenario_document(scenario), indent=1) + "\n")
        except OSError as error:
            raise ScenarioError(f"cannot save scenario to {path}: {error.strerror}") from None
        log.info("scenario saved to %s", path)
        return f"saved: {name}"


def scenario_document(scenario: Scenario) -> dict:
    """The scenario as a JSON-ready dict that parse_scenario accepts (unset optional parts left out)."""
    return scenario.model_dump(mode="json", by_alias=True, exclude_none=True)
