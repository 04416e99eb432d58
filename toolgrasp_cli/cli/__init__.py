"""The ``toolgrasp`` command line: thin wrappers, no science (that lives in the modules).

One face for every command (:mod:`.face`): a model kind is ``--kind``/``--kinds``, a model file
``--model``, an output file ``--out``, an output folder ``--out-dir``. Results go to stdout;
progress bars, the errors and a last line with the elapsed time go to stderr. The commands live
by role: the data and the models (:mod:`.data`), the analyses (:mod:`.evaluate`), planning
(:mod:`.plan`). Heavy modules are imported inside the commands that need them, so that
``toolgrasp plan`` starts fast.
"""

from toolgrasp_cli.cli import data, evaluate, plan  # noqa: F401  (each adds its commands to app)
from toolgrasp_cli.cli.face import app

__all__ = ["app"]
