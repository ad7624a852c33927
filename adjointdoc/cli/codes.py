"""The exit codes of the command line.
"""

from __future__ import annotations

__all__ = [
    "EXIT_OK",
    "EXIT_FAIL",
    "EXIT_INPUT",
    "EXIT_NUMERIC",
    "EXIT_INTERNAL",
    "EXIT_INTERRUPTED",
]


EXIT_OK, EXIT_FAIL, EXIT_INPUT, EXIT_NUMERIC = 0, 1, 2, 3
#: an unexpected exception (a bug): one line, the traceback in a file
EXIT_INTERNAL = 4
EXIT_INTERRUPTED = 130
