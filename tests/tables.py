"""Reading the reports' markdown tables in tests: rows as cells, whatever the column padding."""

from __future__ import annotations


def table_rows(md: str) -> list[tuple[str, ...]]:
    """The stripped cells of every table row in ``md``, header rows included, separators not."""
    rows = []
    for line in md.splitlines():
        line = line.strip()
        if len(line) < 2 or not (line.startswith("|") and line.endswith("|")):
            continue
        cells = tuple(c.strip() for c in line[1:-1].split("|"))
        if all(c and set(c) <= set(":-") for c in cells):
            continue
        rows.append(cells)
    return rows


def has_row(md: str, *cells: str) -> bool:
    """Whether a table row of ``md`` has ``cells`` side by side (all of a row's, or a run)."""
    n = len(cells)
    return any(row[i : i + n] == cells for row in table_rows(md) for i in range(len(row) - n + 1))
