"""Shared fixtures: the project's configs, a DIRECT-mode world (one per test module), a small
simulated dataset, and small synthetic D1 and D2 tables (``d1``, ``d2``: tests/synthetic.py)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pytest

from toolgrasp_cli.config import Config, load_config

from .synthetic import SMALL, synthetic_trials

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


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real (simulated) dataset: D1's book, pencils and crayons with every action (360 trials
    would be slow; the front and back-centre positions, 180 trials, about 20 s on one core)."""
    from toolgrasp_cli.collect import collect

    out = tmp_path_factory.mktemp("data") / "small.mcap"
    grid = tmp_path_factory.mktemp("grid") / "small.toml"
    text = (CONFIGS / "datasets" / "d1.toml").read_text()
    text = text.replace('name = "d1"', 'name = "small"').replace(
        "positions = [[0.10, 0.0], [0.24, 0.0], [0.17, 0.06], [0.17, -0.06]]",
        "positions = [[0.10, 0.0], [0.24, 0.0]]",
    )
    grid.write_text(text)
    collect(str(grid), out, config_dir=CONFIGS, workers=1, objects=["book", "pencils", "crayons"])
    return out


@pytest.fixture(scope="module")
def d1() -> pd.DataFrame:
    return synthetic_trials("d1", seed=0, **SMALL)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def d2() -> pd.DataFrame:
    return synthetic_trials("d2", seed=0, **SMALL)  # type: ignore[arg-type]
