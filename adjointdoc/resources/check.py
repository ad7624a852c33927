"""The check of an estimate against the limits: a :class:`ResourceError` naming
the key that drives the cost, the estimate, the limit and the option that raises it.
"""

from __future__ import annotations

import math
from typing import Any

from adjointdoc.errors import ResourceError
from adjointdoc.resources.estimate import scenario_dict
from adjointdoc.resources.limits import GB, Estimate, Limits, format_gb
from adjointdoc.scenario import Scenario

__all__ = ["check", "describe_seconds"]


# ==================================================================== check
def describe_seconds(s: float) -> str:
    """``"about 3 min"``-style text of a duration."""
    if not math.isfinite(s):
        return "forever"
    for unit, size in (("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if s >= 2 * size:
            return f"about {s / size:.3g} {unit}"
    return f"about {s:.2g} s"


def _toward(key: str, value: Any, default: Any) -> str:
    """What to do with ``key`` to bring the cost down: the way back to its default.

    A key below its default that drives the cost (a small region: fine cells, many
    substeps) must be raised, not lowered.
    """
    numeric = all(isinstance(x, int | float) and not isinstance(x, bool)
                  for x in (value, default))
    if numeric and value < default:
        return f"raise {key} (toward {default!r})"
    if numeric:
        return f"lower {key}"
    return f"set {key}={default!r}"


def _driver(kind: str, scenario: dict[str, Any] | None, estimate_of, base: float,
            options: dict[str, tuple[Any, Any]]) -> tuple[str, str, str]:
    """The scenario key (or option) whose default removes the most cost, its text and fix."""

    candidates: list[tuple[float, str, Any, Any, dict]] = []
    if scenario is not None:
        default = Scenario().to_dict()
        for k, v in scenario.items():
            if k in default and v != default[k]:
                candidates.append((0.0, k, v, default[k], {**scenario, k: default[k]}))
    best = None
    for _, k, v, dv, changed in candidates:
        cost = estimate_of(changed, None)
        if best is None or cost < best[0]:
            best = (cost, k, v, dv)
    for k, (v, dv) in options.items():
        cost = estimate_of(scenario, {k: dv})
        if best is None or cost < best[0]:
            best = (cost, k, v, dv)
    if best is None or not best[0] < base:
        return "", "", ""
    cost, k, v, dv = best
    amount = format_gb(cost) if kind == "memory" else f"{cost:.2g} operations"
    return k, f"{k}={v!r} drives it (at {dv!r} it would need {amount})", _toward(k, v, dv)


def check(estimate: Estimate, limits: Limits, *, scenario: Any = None,
          estimate_of=None, options: dict[str, tuple[Any, Any]] | None = None,
          fix: str = "") -> None:
    """Refuse an estimate above the limits.

    Parameters
    ----------
    estimate : Estimate
    limits : Limits
    scenario : Scenario or dict, optional
        The scenario behind the estimate, to name the key that drives the cost.
    estimate_of : callable, optional
        ``estimate_of(scenario_dict, options_or_None) -> Estimate``, to re-estimate
        with one key at its default.
    options : dict, optional
        Non-scenario drivers, ``name -> (value, default)`` (``maxiter``).
    fix : str
        Extra advice appended to the message.

    Raises
    ------
    ResourceError
        Naming the estimate, the largest item, the limit, the key that drives the
        cost and the option that raises the limit.
    """
    sc = None if scenario is None else scenario_dict(scenario)
    for kind in ("memory", "work"):
        if kind == "memory":
            value, limit = estimate.memory_bytes, limits.memory_bytes
        else:
            value, limit = estimate.operations, limits.work
        if value <= limit:
            continue
        item = estimate.largest(kind)
        key, drive, toward = "", "", ""
        if estimate_of is not None:
            def cost(d, opts, kind=kind):
                e = estimate_of(d, opts)
                return e.memory_bytes if kind == "memory" else e.operations

            key, drive, toward = _driver(kind, sc, cost, value, options or {})
        if kind == "memory":
            need = (f"{estimate.label} would need about {format_gb(value)} of memory "
                    f"(largest item: {item.what}), above the limit of {format_gb(limit)} "
                    f"({limits.memory_source})")
            raise_with = f"--max-memory-gb {value / GB * 1.1:.3g}" \
                if math.isfinite(value) else "--max-memory-gb"
        else:
            need = (f"{estimate.label} would take about {value:.3g} operations "
                    f"({describe_seconds(estimate.seconds)} on one core; largest item: "
                    f"{item.what}), above the work limit of {limit:.3g} operations")
            raise_with = f"--max-work {value * 1.1:.2g}" if math.isfinite(value) \
                else "--max-work"
        lower = toward if key else f"reduce {', '.join(item.keys) or 'the sizes'}"
        drive = f"; {drive}" if drive else ""
        raise ResourceError(
            f"{need}{drive}: {lower}{fix}, or raise the limit with {raise_with} if the "
            f"machine can afford it"
        )
