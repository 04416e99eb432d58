"""Shared fixtures: the project's configs and a DIRECT-mode world (one per test module)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from toolgrasp_cli.config import Config, load_config

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


@pytest.fixture(scope="session")
def cfg() -> Config:
    return load_config(CONFIGS)


@pytest.fixture(scope="module")
def world(cfg: Config) -> Iterator[object]:
    from toolgrasp_cli.world.client import World

    with World(cfg) as w:
        yield w
