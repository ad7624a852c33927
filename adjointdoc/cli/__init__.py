"""The ``adjointdoc`` command line.

Subcommands: ``run``, ``paper``, ``verify``, ``study``, ``plot``, ``animate``,
``evaluate``, ``fly``.
Every error adjointdoc raises on purpose is printed as one line without a
traceback, with exit code 2 (bad input) or 3 (numerical failure); a failed
verification exits with 1. Any other exception is a bug: it is printed as one
line naming the command and the file holding the full traceback, with exit
code 4. Arguments, paths and the resources a command needs are checked before
any work starts.

Modules: :mod:`~adjointdoc.cli.entry` (:func:`main`), :mod:`~adjointdoc.cli.parser`,
:mod:`~adjointdoc.cli.commands`, :mod:`~adjointdoc.cli.checks` and
:mod:`~adjointdoc.cli.codes`; ``python -m adjointdoc.cli`` runs :func:`main`.
"""

from adjointdoc.cli.codes import (
    EXIT_FAIL,
    EXIT_INPUT,
    EXIT_INTERNAL,
    EXIT_INTERRUPTED,
    EXIT_NUMERIC,
    EXIT_OK,
)
from adjointdoc.cli.entry import main
from adjointdoc.cli.parser import build_parser

__all__ = [
    "main",
    "build_parser",
    "EXIT_OK",
    "EXIT_FAIL",
    "EXIT_INPUT",
    "EXIT_NUMERIC",
    "EXIT_INTERNAL",
    "EXIT_INTERRUPTED",
]
