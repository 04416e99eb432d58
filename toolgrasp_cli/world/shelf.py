"""Shelf geometry as plain boxes in the shelf frame: the cell inside a bookcase of boards.

The same list of boxes builds the physics world, the arm's collision world and the grasp
evaluator's obstacle set, so the three can never disagree about where the shelf is.
"""

from __future__ import annotations

from toolgrasp_cli.config import ShelfConfig
from toolgrasp_cli.geometry import BoxGeom


def _box(name: str, lo: tuple[float, float, float], hi: tuple[float, float, float]) -> BoxGeom:
    c = tuple((a + b) / 2 for a, b in zip(lo, hi, strict=True))
    h = tuple((b - a) / 2 for a, b in zip(lo, hi, strict=True))
    return BoxGeom(name, c, h)  # type: ignore[arg-type]


def shelf_boxes(cfg: ShelfConfig) -> list[BoxGeom]:
    """Boards of a bookcase whose middle cell is the target cell.

    The target cell spans ``x in [0, depth]``, ``y in [-width/2, width/2]``, ``z in [0, height]``.
    Around it: side walls, ceiling, back panel, ``side_cells`` neighbouring cells on each side, a
    row of cells above, and the lower part of the bookcase down to the room floor. The cell floor
    board is named ``floor`` and the walls ``wall_right`` (-y) / ``wall_left`` (+y), ``ceiling``
    and ``back`` so that callers can pick out the surfaces of the target cell.
    """
    W, H, D, t = cfg.cell_width, cfg.cell_height, cfg.cell_depth, cfg.board_thickness
    ground = -cfg.floor_height
    n = cfg.side_cells
    # Vertical walls between columns: column c spans y in [c*(W+t) - W/2, c*(W+t) + W/2].
    col_lo = -n * (W + t) - W / 2 - t
    col_hi = n * (W + t) + W / 2 + t
    top = 2 * H + 2 * t  # one row of cells above the target row
    boxes: list[BoxGeom] = []
    # Horizontal boards: the target floor, the ceiling, the top, and boards below down to ground.
    boxes.append(_box("floor", (0.0, col_lo, -t), (D, col_hi, 0.0)))
    boxes.append(_box("ceiling", (0.0, col_lo, H), (D, col_hi, H + t)))
    boxes.append(_box("top", (0.0, col_lo, top), (D, col_hi, top + t)))
    z = -t - H - t
    k = 0
    while z > ground + t:
        boxes.append(_box(f"board_below_{k}", (0.0, col_lo, z), (D, col_hi, z + t)))
        z -= H + t
        k += 1
    boxes.append(_box("plinth", (0.0, col_lo, ground), (D, col_hi, ground + t)))
    for c in range(-n, n + 2):
        y0 = c * (W + t) - W / 2 - t
        name = "wall_right" if c == 0 else "wall_left" if c == 1 else f"wall_{c}"
        boxes.append(_box(name, (0.0, y0, ground), (D, y0 + t, top + t)))
    boxes.append(_box("back", (D, col_lo, ground), (D + t, col_hi, top + t)))
    return boxes
