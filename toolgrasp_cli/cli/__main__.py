"""``python -m toolgrasp_cli.cli``: the ``toolgrasp`` command of this checkout."""

from toolgrasp_cli.cli import app

app()
