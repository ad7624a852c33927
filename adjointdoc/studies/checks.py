"""The checks of a study file's tables: methods, sweep values, variants,
calibration and the scenarios of the sweep points.
"""

from __future__ import annotations

import itertools
from typing import Any

from adjointdoc.errors import ConfigError, ValidationError, did_you_mean
from adjointdoc.methods import METHODS, get_method
from adjointdoc.scenario import Scenario


def check_methods(methods: Any) -> tuple[str, ...]:
    """The study's method names, each one of the Table I methods."""
    if isinstance(methods, str) or not isinstance(methods, list | tuple) or not methods:
        raise ConfigError(
            f"study key methods={methods!r} must be a non-empty list; allowed entries: "
            f"{list(METHODS)}"
        )
    for m in methods:
        get_method(m, "study key methods:")
    if len(set(methods)) != len(methods):
        raise ConfigError(f"study key methods={list(methods)!r} lists a method twice")
    return tuple(methods)


def check_values(sweep: Any, base: Scenario) -> dict[str, tuple]:
    """Each swept key and value on its own, coerced to the key's type."""
    if not isinstance(sweep, dict):
        raise ConfigError(f"study key sweep={sweep!r} must map scenario keys to lists")
    allowed = list(base.to_dict())
    out: dict[str, tuple] = {}
    for key, values in sweep.items():
        if key not in allowed:
            extra = did_you_mean(key, allowed, sentence=True)
            raise ConfigError(
                f"sweep key {key!r} is not a scenario key.{extra} Allowed keys: "
                f"{', '.join(allowed)}"
            )
        if isinstance(values, str) or not isinstance(values, list | tuple) or not values:
            raise ConfigError(
                f"sweep key {key}={values!r} must be a non-empty list of values, e.g. "
                f"{key} = [{getattr(base, key)!r}]"
            )
        want = type(getattr(base, key))
        clean = []
        for v in values:
            try:
                # The dataclass coerces and range-checks a single change cheaply.
                clean.append(getattr(Scenario.from_dict({key: v}), key))
            except ConfigError as e:
                raise ConfigError(f"sweep key {key}: {e}") from None
            except ValidationError:
                # Out of range only in combination with the base; checked below.
                if want is float and isinstance(v, int) and not isinstance(v, bool):
                    v = float(v)
                clean.append(v)
        if len(set(clean)) != len(clean):
            raise ConfigError(
                f"sweep key {key}={list(values)!r} repeats a value; each value is one "
                f"coordinate of the study Dataset, so list it once"
            )
        out[key] = tuple(clean)
    return out


def check_variants(variants: Any, base: Scenario) -> dict[str, dict[str, Any]]:
    """Each variant is a name and a table of scenario overrides that make a valid scenario."""
    if not isinstance(variants, dict):
        raise ConfigError(
            f"study key variants={variants!r} must be a table of tables ([variants.NAME] "
            f"with scenario keys)"
        )
    out = {}
    for name, over in variants.items():
        if not isinstance(over, dict):
            raise ConfigError(
                f"variant {name!r} must be a table of scenario keys ([variants.{name}]), "
                f"got {over!r}"
            )
        try:
            sc = base.replace(**over) if over else base
        except (ConfigError, ValidationError) as e:
            raise ConfigError(f"variant {name!r}: {e}") from None
        out[str(name)] = {k: getattr(sc, k) for k in over}
    return out


def check_calibrate(cal: Any, base: Scenario) -> dict[str, Any] | None:
    """The study's calibration entry, checked against the base scenario, or None."""
    if cal is None:
        return None
    if not isinstance(cal, dict) or set(cal) != {"key", "uniform"}:
        raise ConfigError(
            f"study key calibrate={cal!r} must be a table with exactly 'key' and 'uniform', "
            f'e.g. [calibrate] key = "speed_max_kmh", uniform = 0.2978'
        )
    key, target = cal["key"], cal["uniform"]
    if key not in base.to_dict() or not isinstance(getattr(base, key), float):
        raise ConfigError(f"calibrate key {key!r} must be a float scenario key "
                          f"(e.g. speed_max_kmh)")
    if isinstance(target, bool) or not isinstance(target, int | float) or not 0 < target < 1:
        raise ConfigError(f"calibrate uniform={target!r} must be a P_t in (0, 1), e.g. 0.2978")
    return {"key": key, "uniform": float(target)}


def check_points(sweep: dict[str, tuple], base: Scenario,
                  variants: dict | None = None) -> None:
    """Every sweep point (with every variant) makes a valid scenario."""
    keys = list(sweep)
    for combo in itertools.product(*sweep.values()):
        for name, over in (variants or {None: {}}).items():
            point = dict(zip(keys, combo, strict=True))
            try:
                base.replace(**point, **over)
            except ValidationError as e:
                where = f"sweep point {point}" + (f" with variant {name!r}" if name else "")
                raise ConfigError(f"{where} gives an invalid scenario: {e}") from None
