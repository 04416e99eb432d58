"""Creating PyBullet clients: the one place that imports PyBullet and connects, so every client
is explicit and the import and connection print nothing.
"""

from __future__ import annotations

import ctypes
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Silence what the C++ side prints on file descriptor 1 while connecting ("argv[0]=")."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # no real stdout (e.g. captured)
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), fd)
            yield
    finally:
        _flush_c_stdio()
        os.dup2(saved, fd)
        os.close(saved)


@contextmanager
def _quiet_import() -> Iterator[None]:
    """Silence file descriptors 1 and 2 while PyBullet is imported: its C extension prints
    "pybullet build time: ..." to stderr, once per process (the driver and every worker)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved: list[tuple[int, int]] = []
    try:
        with open(os.devnull, "wb") as null:
            for fd in (1, 2):
                try:
                    saved.append((fd, os.dup(fd)))
                except OSError:  # no such descriptor: nothing to silence
                    continue
                os.dup2(null.fileno(), fd)
            yield
    finally:
        _flush_c_stdio()
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)


def _flush_c_stdio() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # pragma: no cover - no C library to flush
        pass


with _quiet_import():  # PyBullet prints its build time (to stderr) on import; keep output clean
    import pybullet as pb
    from pybullet_utils.bullet_client import BulletClient


class Client(BulletClient):
    """A PyBullet client that says which physics server it talks to."""

    @property
    def client_id(self) -> int:
        """The physics client id that pybullet's module-level functions take (``physicsClientId``)."""
        return int(self._client)


def connect_direct() -> Client:
    """A new DIRECT-mode (headless) PyBullet client."""
    with _quiet_stdout():
        return Client(connection_mode=pb.DIRECT)
