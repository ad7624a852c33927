"""Study and Table I methods: a registry, a run budget and the built-in methods.

``@register("name", label=...)`` turns ``fn(case) -> MethodResult`` into a
method of studies (:func:`adjointdoc.studies.run_case`) and of Table I
(``adjointdoc paper``); :class:`Budget` holds the iteration limits and sample
sizes that a ``quick`` flag used to scatter. The built-in methods
(:mod:`adjointdoc.methods.builtin`) are registered on import.
"""

from adjointdoc.methods import builtin  # noqa: F401 (registers the built-in methods)
from adjointdoc.methods.budget import Budget
from adjointdoc.methods.registry import (
    COSTS,
    METHODS,
    Case,
    Method,
    MethodResult,
    get_method,
    register,
    table_methods,
)

__all__ = ["Budget", "Case", "Method", "MethodResult", "METHODS", "COSTS", "register",
           "get_method", "table_methods"]
