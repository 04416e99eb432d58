"""Markdown tables of the reports: one writer, :meth:`pandas.DataFrame.to_markdown` (tabulate).

Cells are formatted here, before tabulate sees them, and tabulate is told not to parse numbers,
so a cell reads as the analysis wrote it ("0.50" stays "0.50", a count stays an integer).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import pandas as pd


def markdown_table(
    table: pd.DataFrame | Sequence[Sequence[object]],
    columns: Sequence[str] | None = None,
    *,
    float_format: str | None = None,
    missing: str = "",
) -> str:
    """A pipe table (no trailing newline) of a frame, or of ``rows`` under ``columns``; floats
    formatted with ``float_format`` (``str`` if ``None``), missing values written ``missing``."""
    if isinstance(table, pd.DataFrame):
        df = table
    else:
        names = None if columns is None else list(columns)
        df = pd.DataFrame(list(table), columns=names, dtype=object)
    df = df.set_axis([str(c) for c in df.columns], axis=1)
    cells = df.map(lambda v: _cell(v, float_format, missing))
    return str(cells.to_markdown(index=False, disable_numparse=True))


def _cell(v: object, float_format: str | None, missing: str) -> str:
    if pd.api.types.is_scalar(v) and pd.isna(v):
        return missing
    if isinstance(v, float) and float_format is not None:
        return format(v, float_format)
    return str(v)


def percent(v: Any, missing: str = "-") -> str:
    """A share (0-1) as a percentage to a tenth (``0.125`` -> ``12.5%``), ``missing`` where it
    is undefined (None, NaN)."""
    return missing if v is None or not math.isfinite(float(v)) else f"{float(v):.1%}"
