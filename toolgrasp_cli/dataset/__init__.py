"""Trial datasets: records, MCAP I/O and the pandas trial table.

The names below are imported lazily so that ``import toolgrasp_cli.dataset`` stays cheap (no
pandas, no mcap, no pybullet) for code that only needs :mod:`toolgrasp_cli.dataset.records`.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from toolgrasp_cli.dataset.mcap_io import (
        DatasetError,
        DatasetWriter,
        ReadResult,
        completed_ids,
        finalize,
        load_clouds,
        read_metadata,
        read_records,
    )
    from toolgrasp_cli.dataset.table import load_trials

_LAZY = {
    "DatasetError": "mcap_io",
    "DatasetWriter": "mcap_io",
    "ReadResult": "mcap_io",
    "completed_ids": "mcap_io",
    "finalize": "mcap_io",
    "load_clouds": "mcap_io",
    "read_metadata": "mcap_io",
    "read_records": "mcap_io",
    "load_trials": "table",
}

__all__ = [
    "DatasetError",
    "DatasetWriter",
    "ReadResult",
    "completed_ids",
    "finalize",
    "load_clouds",
    "load_trials",
    "read_metadata",
    "read_records",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
