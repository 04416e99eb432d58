"""The worker count a ``--workers`` value asks for, and the tasks cut for the workers."""

from __future__ import annotations

import os

from toolgrasp_cli.progress import task_chunks, worker_count


def test_workers_zero_or_none_mean_one_a_core_and_a_number_is_taken_as_it_is() -> None:
    cores = os.cpu_count() or 1
    assert worker_count(0) == worker_count(None) == cores
    assert worker_count(1) == 1 and worker_count(3) == 3


def test_tasks_keep_every_item_once_in_order_about_three_a_worker() -> None:
    items = list(range(20))
    tasks = task_chunks(items, 2)
    assert [i for t in tasks for i in t] == items
    assert [len(t) for t in tasks] == [4] * 5  # ceil(20 / 6) items a task
    assert max(map(len, task_chunks(list(range(100)), 2))) == 5  # at most five a task
