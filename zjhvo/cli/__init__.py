"""The ``zjhvo`` command line: thin wrappers that parse arguments and call library functions.

Exit codes: 0 done; 1 done, with findings or failed sequences (``validate``, ``convert``);
2 a usage error or a ``ZjhvoError`` (bad input, printed as ``error: ...``); 3 an internal error
(a bug: one line asking for a report; ``--debug`` shows the traceback); 130 interrupted.
"""

from . import convert, demo, evaluate, pairs, root, view  # noqa: F401 - each registers its commands
from .app import GRID_CONVENTION, GRID_RESOLUTION_M, GRID_SIZE, configure_logging, main

__all__ = ["GRID_CONVENTION", "GRID_RESOLUTION_M", "GRID_SIZE", "configure_logging", "main"]
