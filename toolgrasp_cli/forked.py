"""A function of several shares of work at once, on forked copies of this process
(:func:`run_shares`): the grasp evaluator's reach stage uses it to spread a plan tree's IK
over the cores when it is the only work of its process (``docs/design.md``, "The reach stage
over the cores")."""

from __future__ import annotations

import os
import pickle
import select
import signal
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

S = TypeVar("S")
R = TypeVar("R")

CAN_FORK = sys.platform.startswith("linux") and hasattr(os, "fork")
"""Whether :func:`run_shares` forks here. Elsewhere it computes every share in this process:
on macOS a fork without an exec is unsafe once system frameworks are loaded, and Windows
cannot fork."""

CHILD_GRACE_S = 5.0
"""How long a child may take beyond :data:`CHILD_SLOWER` times this process's own share before
it is taken for stuck, killed, and its share computed here."""
CHILD_SLOWER = 4.0
"""See :data:`CHILD_GRACE_S`: the shares are cut to cost about the same."""


def run_shares(fn: Callable[[S], R], shares: Sequence[S]) -> list[R]:
    """``[fn(s) for s in shares]``, the first share in this process and each other one in a
    child process forked for it, all at the same time.

    Each child is a copy of this process, so ``fn`` may be a closure over anything here (a
    PyBullet client included: each child steps its own copy). A child computes its share,
    sends the result back pickled through a pipe, and leaves by ``os._exit`` (none of this
    process's buffers or exit handlers run twice). It never writes to the terminal: its
    warnings are silenced. Where a child cannot be forked or fails (an exception, a signal, a
    result that does not unpickle, no result within :data:`CHILD_GRACE_S` of its time), its
    share is computed here instead. So the results are ``fn``'s either way, and for a
    deterministic ``fn`` the same as computing every share here. Where this process's own
    share raises (Ctrl-C included), the children are killed and reaped before the exception
    goes on.
    """
    if len(shares) <= 1 or not CAN_FORK:
        return [fn(s) for s in shares]
    children: dict[int, tuple[int, int]] = {}  # share index -> (pid, read end of its pipe)
    try:
        for k in range(1, len(shares)):
            read, write = os.pipe()
            try:
                pid = os.fork()
            except OSError:  # no process to be had: this share is computed here
                os.close(read)
                os.close(write)
                continue
            if pid == 0:  # pragma: no cover (the child: coverage does not follow it)
                _child(fn, shares[k], read, write)
            os.close(write)
            children[k] = (pid, read)
        t0 = time.monotonic()
        out = [fn(shares[0])]
        deadline = time.monotonic() + CHILD_SLOWER * (time.monotonic() - t0) + CHILD_GRACE_S
        for k in range(1, len(shares)):
            got = None
            if k in children:
                got = _collect(*children[k], deadline)
                del children[k]  # reaped by _collect
            out.append(got[0] if got is not None else fn(shares[k]))
        return out
    finally:
        for pid, read in children.values():  # only where this process's own work raised
            _reap(pid, read, kill=True)


def _collect(pid: int, read: int, deadline: float) -> tuple[Any] | None:
    """A child's result (in a 1-tuple), or None where it failed or missed ``deadline``; the
    child is reaped either way."""
    chunks: list[bytes] = []
    ok = True
    while True:
        left = deadline - time.monotonic()
        if left <= 0 or not select.select([read], [], [], left)[0]:
            ok = False  # stuck: killed below
            break
        chunk = os.read(read, 1 << 20)
        if not chunk:  # the child closed its end: done
            break
        chunks.append(chunk)
    status = _reap(pid, read, kill=not ok)
    if not ok or status != 0 or not chunks:
        return None
    try:
        return (pickle.loads(b"".join(chunks)),)
    except Exception:  # a truncated or foreign payload
        return None


def _reap(pid: int, read: int, *, kill: bool) -> int:
    """Close a child's pipe, kill it first if asked, wait for it; its exit code (-1 if it
    was gone already)."""
    try:
        os.close(read)
    except OSError:  # closed already (an interrupt between the two)
        pass
    try:
        if kill:
            os.kill(pid, signal.SIGKILL)
        return os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])
    except (ProcessLookupError, ChildProcessError):
        return -1


def _child(fn: Callable[[S], R], share: S, read: int, write: int) -> None:  # pragma: no cover
    """The forked child's whole life: ``fn(share)`` into the pipe, then ``os._exit``."""
    code = 1
    try:
        os.close(read)
        warnings.simplefilter("ignore")  # this copy's terminal is the parent's: stay silent
        payload = pickle.dumps(fn(share), protocol=pickle.HIGHEST_PROTOCOL)
        with os.fdopen(write, "wb") as f:
            f.write(payload)
        code = 0
    except BaseException:  # reported by the exit code: the parent computes the share
        pass
    finally:
        os._exit(code)
