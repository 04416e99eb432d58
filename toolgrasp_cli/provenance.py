"""Which code produced a dataset: a digest of the package's own sources.

The version number changes only with releases; the digest changes with any edit, so a dataset
resumed by different code is noticed (``collect`` warns) and ``inspect`` can show it.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path


@functools.cache
def code_digest() -> str:
    """The first 16 hex digits of the sha256 of every ``.py`` file of the package (path and
    content, in path order)."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode())
        h.update(b"\0")
        h.update(path.read_bytes())
    return h.hexdigest()[:16]
