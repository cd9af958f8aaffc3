from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.server.console import Console, console, fast_settings


@pytest.fixture
def app_console(tmp_path) -> Iterator[Console]:
    with console(fast_settings(tmp_path / "data")) as running:
        yield running
