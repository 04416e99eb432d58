"""Progress hooks of the long steps (training, cross-validation, planning reports), and the
worker tasks whose completion moves them (:func:`task_chunks`, :func:`worker_count`).

A long function takes ``on_progress(done, total)`` (:data:`ProgressHook`) and calls it as its
steps finish; the command line turns the calls into a progress bar. Nothing here is heavy to
import.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable, Sequence
from typing import Any, TypeVar

T = TypeVar("T")

ProgressHook = Callable[[int, int], None]
"""``on_progress(done, total)``."""


def step_counter(total: int, on_progress: ProgressHook | None) -> Callable[[], None]:
    """A callback that counts the steps of a ``total`` and reports ``on_progress(done, total)``
    after each one."""
    done = 0

    def step() -> None:
        nonlocal done
        done += 1
        if on_progress is not None:
            on_progress(done, total)

    return step


def counted(items: Iterable[Any], total: int, on_progress: ProgressHook | None) -> list[Any]:
    """The items as a list, reporting ``on_progress(done, total)`` as each one arrives."""
    step = step_counter(total, on_progress)
    out: list[Any] = []
    for item in items:
        out.append(item)
        step()
    return out


def worker_count(workers: int | None) -> int:
    """The worker processes a ``--workers`` value asks for: 0 or None means one a core."""
    return workers or os.cpu_count() or 1


def task_chunks(items: Sequence[T], n_workers: int, most: int = 5) -> list[list[T]]:
    """``items`` cut into worker tasks of at most ``most``, about three a worker: a task builds
    its world (and loads its model) once for its items, three a worker balance uneven items,
    and a finished task moves the progress bar."""
    size = max(1, min(most, math.ceil(len(items) / (3 * max(1, n_workers)))))
    return [list(items[i : i + size]) for i in range(0, len(items), size)]
