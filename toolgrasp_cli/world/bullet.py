"""Creating PyBullet clients: the one place that connects, so every client is explicit."""

from __future__ import annotations

import ctypes
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pybullet_utils.bullet_client import BulletClient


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


def _flush_c_stdio() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # pragma: no cover - no C library to flush
        pass


def connect_direct() -> BulletClient:
    """A new DIRECT-mode (headless) PyBullet client."""
    with _quiet_stdout():
        import pybullet as pb
        from pybullet_utils.bullet_client import BulletClient

        return BulletClient(connection_mode=pb.DIRECT)
