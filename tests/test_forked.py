"""run_shares: shares computed in forked children, and what happens when a child fails."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from toolgrasp_cli import forked
from toolgrasp_cli.forked import run_shares

pytestmark = pytest.mark.skipif(not forked.CAN_FORK, reason="forks on Linux only")

PARENT = os.getpid()


def _mark(folder: Path) -> None:
    """In a child: leave its pid in ``folder``, for :func:`_reaped`."""
    if os.getpid() != PARENT:
        (folder / str(os.getpid())).write_text("")


def _reaped(folder: Path) -> bool:
    """Whether every child that marked ``folder`` is gone and waited for (other children of
    this process, e.g. a process pool's workers, are not asked about)."""
    pids = [int(p.name) for p in folder.iterdir()]
    for pid in pids:
        try:
            os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:  # not a child of ours any more: reaped
            continue
        return False
    return bool(pids)


def test_each_share_but_the_first_is_computed_in_a_child_of_its_own(tmp_path: Path) -> None:
    me = os.getpid()

    def fn(s: list[int]) -> tuple[list[int], int, list[int]]:
        _mark(tmp_path)
        return s, os.getpid(), [v * v for v in s]

    got = run_shares(fn, [[1, 2], [3], [4, 5, 6]])
    assert [g[0] for g in got] == [[1, 2], [3], [4, 5, 6]]  # in order
    assert [g[2] for g in got] == [[1, 4], [9], [16, 25, 36]]
    pids = [g[1] for g in got]
    assert pids[0] == me and me not in pids[1:] and len(set(pids)) == 3
    assert _reaped(tmp_path)


def test_a_child_that_fails_has_its_share_computed_here(tmp_path: Path) -> None:
    me = os.getpid()

    def fn(s: int) -> tuple[int, int]:
        _mark(tmp_path)
        if os.getpid() != me and s == 2:
            raise RuntimeError("only in the child")
        if os.getpid() != me and s == 3:
            os.kill(os.getpid(), signal.SIGKILL)  # a crash: no exit code of its own
        return s * 10, os.getpid()

    got = run_shares(fn, [1, 2, 3, 4])
    assert [g[0] for g in got] == [10, 20, 30, 40]
    assert got[1][1] == me and got[2][1] == me  # the failed ones, here
    assert got[3][1] != me
    assert _reaped(tmp_path)


def test_a_stuck_child_is_killed_and_its_share_computed_here(monkeypatch, tmp_path: Path) -> None:
    me = os.getpid()
    monkeypatch.setattr(forked, "CHILD_GRACE_S", 0.5)

    def fn(s: int) -> int:
        _mark(tmp_path)
        if os.getpid() != me:
            signal.pause()  # never returns (as a deadlocked child would not)
        return -s

    assert run_shares(fn, [1, 2]) == [-1, -2]
    assert _reaped(tmp_path)


def test_an_error_in_this_process_share_reaps_the_children(tmp_path: Path) -> None:
    me = os.getpid()

    def fn(s: int) -> int:
        _mark(tmp_path)
        if os.getpid() == me:
            deadline = time.monotonic() + 10.0  # the children are at work (marked) first
            while len(list(tmp_path.iterdir())) < 2 and time.monotonic() < deadline:
                time.sleep(0.01)
            raise ValueError("this process's own share")
        signal.pause()
        return s

    with pytest.raises(ValueError, match="own share"):
        run_shares(fn, [1, 2, 3])
    assert _reaped(tmp_path)


def test_one_share_or_no_fork_stays_in_this_process(monkeypatch) -> None:
    me = os.getpid()
    assert run_shares(lambda s: os.getpid(), [0]) == [me]
    monkeypatch.setattr(forked, "CAN_FORK", False)
    assert run_shares(lambda s: os.getpid(), [0, 1, 2]) == [me, me, me]
