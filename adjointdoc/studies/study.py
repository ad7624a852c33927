"""A study as data: :class:`Study`, the study file (:func:`load_study`), the
checks of its tables (methods, sweep values, variants, calibration and the
scenarios of the sweep points) and of its size against the machine's limits.
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from adjointdoc import resources
from adjointdoc.baselines import calibrate
from adjointdoc.errors import ConfigError, ResourceError, ValidationError, did_you_mean
from adjointdoc.methods import METHODS, get_method
from adjointdoc.scenario import Scenario, read_toml, resolve_file_keys
from adjointdoc.studies.cases import case_key

__all__ = ["Study", "load_study"]


def _check_methods(methods: Any) -> tuple[str, ...]:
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


def _check_values(sweep: Any, base: Scenario) -> dict[str, tuple]:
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


def _check_variants(variants: Any, base: Scenario) -> dict[str, dict[str, Any]]:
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


def _check_calibrate(cal: Any, base: Scenario) -> dict[str, Any] | None:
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


def _check_points(sweep: dict[str, tuple], base: Scenario,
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


_STUDY_KEYS = ("name", "scenario_file", "scenario", "sweep", "variants", "calibrate", "methods",
               "maxiter", "output", "quick")
#: sweeps of at most this many points are checked point by point when loaded; larger
#: ones after the resource check, so that an oversized study is refused at once
VALIDATE_AT_LOAD = 100_000


# ==================================================================== study
@dataclass(frozen=True)
class Study:
    """A validated parameter study.

    Parameters
    ----------
    name : str
        Label, stored in the Dataset attributes and used for the NetCDF name.
    base : Scenario
        The scenario every case starts from.
    sweep : dict of str to tuple
        Scenario key -> values, in file order; one dimension per key, and the
        cases are the full product.
    variants : dict of str to dict
        Optional: name -> scenario overrides; one more dimension, ``variant``,
        after the swept keys (for changes that set several keys together).
    calibrate : dict, optional
        ``{"key": KEY, "uniform": P}``: every sweep point's scenario gets the value
        of the float key KEY (e.g. ``speed_max_kmh``) at which the uniform baseline
        scores P (:func:`adjointdoc.baselines.calibrate`), so that every point of
        the study is compared at the same baseline.
    methods : tuple of str
        Among the registered methods, :data:`adjointdoc.methods.METHODS`.
    maxiter : int
        Iterations of the optimising methods (``doc_adjoint``, ``doc_mixture``,
        ``static_optimum``); ignored by the baselines.
    output : str
        Output folder.
    quick : bool
        Whether ``base`` was built from :meth:`Scenario.quick`.
    limits : adjointdoc.resources.Limits, optional
        Memory and work bounds (default: the machine's); the number of cases is
        checked against them before the sweep's points are built.

    Raises
    ------
    ConfigError
        On an unknown method or scenario key, a wrong type, an empty or
        repeated sweep list, or a sweep point that makes an invalid scenario
        (sweeps of more than :data:`VALIDATE_AT_LOAD` points are checked point by
        point in :func:`run_study`, after the resource check).
    ResourceError
        If the study has more cases than its records or their scheduling can
        afford under ``limits``.
    """

    name: str
    base: Scenario
    sweep: dict = field(default_factory=dict)
    variants: dict = field(default_factory=dict)
    calibrate: dict | None = None
    methods: tuple = ("uniform", "random", "doc_adjoint")
    maxiter: int = 30
    output: str = "study_output/study"
    quick: bool = False
    limits: Any = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"study key name={self.name!r} must be a non-empty string")
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", self.name) or ".." in self.name:
            # the name becomes OUT/<name>.nc: it must not leave the output folder
            raise ConfigError(
                f"study key name={self.name!r} must be a plain file name (letters, digits, "
                f"'_', '-', '.', no '/' or '..'); use e.g. name = \"pt_vs_n\""
            )
        if not isinstance(self.base, Scenario):
            raise ConfigError(f"study base must be a Scenario, got {type(self.base).__name__}")
        methods = _check_methods(self.methods)
        object.__setattr__(self, "methods", methods)
        if isinstance(self.maxiter, bool) or not isinstance(self.maxiter, int) \
                or self.maxiter < 1:
            raise ConfigError(
                f"study key maxiter={self.maxiter!r} must be an integer >= 1 (allowed: 1 <= "
                f"maxiter); use e.g. maxiter = 30"
            )
        if not isinstance(self.output, str) or not self.output:
            raise ConfigError(
                f"study key output={self.output!r} must be a folder name (a non-empty string)"
            )
        if not isinstance(self.quick, bool):
            raise ConfigError(f"study key quick={self.quick!r} must be true or false")
        sweep = _check_values(self.sweep, self.base)
        object.__setattr__(self, "sweep", sweep)
        object.__setattr__(self, "variants", _check_variants(self.variants, self.base))
        object.__setattr__(self, "calibrate", _check_calibrate(self.calibrate, self.base))
        _check_setters(sweep, self.variants, self.calibrate)
        _check_size(self)
        checked = math.prod(len(v) for v in sweep.values()) <= VALIDATE_AT_LOAD
        if checked:
            _check_points(sweep, self.base, self.variants)
        object.__setattr__(self, "_points_checked", checked)

    # --------------------------------------------------------------- cases
    @property
    def dims(self) -> tuple[str, ...]:
        """Swept keys in file order, then ``variant`` if any (the dimensions before ``case``)."""
        return tuple(self.sweep) + (("variant",) if self.variants else ())

    @property
    def shape(self) -> tuple[int, ...]:
        """Number of values per swept key (and variants), then the number of methods."""
        variants = (len(self.variants),) if self.variants else ()
        return tuple(len(v) for v in self.sweep.values()) + variants + (len(self.methods),)

    @property
    def n_cases(self) -> int:
        return math.prod(self.shape)

    def points(self) -> list[tuple[tuple[int, ...], dict[str, Any]]]:
        """Every sweep point as (index tuple, {key: value}), C order.

        With variants, the point also holds ``"variant": name``.
        """
        values = {**self.sweep, **({"variant": tuple(self.variants)} if self.variants else {})}
        keys = self.dims
        ranges = [range(len(values[k])) for k in keys]
        return [(idx, {k: values[k][i] for k, i in zip(keys, idx, strict=True)})
                for idx in itertools.product(*ranges)]

    def point_scenario(self, point: dict[str, Any]) -> dict[str, Any]:
        """The scenario (plain data) of a sweep point, variant overrides applied, uncalibrated."""
        sc = {**self.base.to_dict(), **{k: v for k, v in point.items() if k != "variant"}}
        if "variant" in point:
            sc.update(self.variants[point["variant"]])
        return sc

    def validate_points(self) -> None:
        """Check every sweep point (done on reading for sweeps up to VALIDATE_AT_LOAD)."""
        if not self._points_checked:
            _check_points(self.sweep, self.base, self.variants)
            object.__setattr__(self, "_points_checked", True)

    def sweep_text(self) -> str:
        """The sweep for messages: ``"n_agents (3 values) x gamma (2 values) x 2 methods"``."""
        parts = [f"{k} ({len(v)} values)" for k, v in self.sweep.items()]
        if self.variants:
            parts.append(f"variant ({len(self.variants)} values)")
        n = len(self.methods)
        return " x ".join([*parts, f"{n} method{'s' if n > 1 else ''}"])

    def cases(self) -> list[dict[str, Any]]:
        """Every case as plain data: ``index``, ``point``, ``scenario`` (dict), ``method``, ``key``.

        ``index`` runs over the swept dimensions and then ``case`` (the methods).
        """
        self.validate_points()
        out = []
        for idx, point in self.points():
            # the swept values are coerced and the points validated: a merge is the replace
            sc = self.point_scenario(point)
            if self.calibrate:
                key = self.calibrate["key"]
                cal, _ = calibrate(Scenario.from_dict(sc), self.calibrate["uniform"], key)
                sc[key] = round(getattr(cal, key), 6)
            for m_i, method in enumerate(self.methods):
                out.append({"index": (*idx, m_i), "point": point, "scenario": sc,
                            "method": method, "key": case_key(sc, method, self.maxiter)})
        return out

    def to_dict(self) -> dict[str, Any]:
        """Plain data (the base scenario in full), for the Dataset attributes."""
        return {"name": self.name, "scenario": self.base.to_dict(),
                "sweep": {k: list(v) for k, v in self.sweep.items()},
                "variants": {k: dict(v) for k, v in self.variants.items()},
                "calibrate": self.calibrate, "methods": list(self.methods),
                "maxiter": self.maxiter, "output": self.output, "quick": self.quick}

    # -------------------------------------------------------- constructors
    @classmethod
    def from_dict(cls, d: dict[str, Any], *, root: str | Path = ".",
                  default_name: str = "study",
                  overrides: list[str] | tuple[str, ...] = (), limits: Any = None) -> Study:
        """Validate a parsed study file.

        Parameters
        ----------
        d : dict
            The TOML tables (see the module docstring for the keys).
        root : path
            Folder that a relative ``scenario_file`` is resolved against.
        default_name : str
            Name when ``d`` has none (the file's stem).
        overrides : list of str
            ``key=value`` scenario overrides applied to the base scenario (the
            sweep still sets the swept keys).
        limits : adjointdoc.resources.Limits, optional
        """
        if not isinstance(d, dict):
            raise ConfigError(f"a study must be a TOML table, got {type(d).__name__}")
        for key in d:
            if key not in _STUDY_KEYS:
                extra = did_you_mean(key, _STUDY_KEYS, sentence=True)
                raise ConfigError(
                    f"unknown study key {key!r}.{extra} Allowed keys: {', '.join(_STUDY_KEYS)}"
                )
        quick = d.get("quick", False)
        if not isinstance(quick, bool):
            raise ConfigError(f"study key quick={quick!r} must be true or false")
        table: dict[str, Any] = {}
        sfile = d.get("scenario_file")
        if sfile is not None:
            if not isinstance(sfile, str):
                raise ConfigError(
                    f"study key scenario_file={sfile!r} must be a path string (relative to "
                    f"the study file)"
                )
            p = Path(sfile) if Path(sfile).is_absolute() else Path(root) / sfile
            if not p.exists():
                raise ConfigError(
                    f"study key scenario_file={sfile!r}: {str(p)!r} does not exist; give a "
                    f"path relative to the study file"
                )
            # a file path in it is relative to the scenario file's folder
            table.update(resolve_file_keys(read_toml(p, "scenario file"), p.parent))
        inline = d.get("scenario", {})
        if not isinstance(inline, dict):
            raise ConfigError(
                f"study key scenario={inline!r} must be a table ([scenario] with scenario keys)"
            )
        table.update(resolve_file_keys(inline, root))
        base = _base_scenario(table, quick)
        if overrides:
            base = base.with_overrides(list(overrides))
        sweep = d.get("sweep", {})
        if not isinstance(sweep, dict):
            raise ConfigError(
                f"study key sweep={sweep!r} must be a table ([sweep] mapping scenario keys to "
                f"lists of values)"
            )
        _check_overrides(overrides, sweep, d.get("variants", {}), d.get("calibrate"))
        return cls(name=d.get("name", default_name), base=base, sweep=sweep,
                   variants=d.get("variants", {}), calibrate=d.get("calibrate"),
                   methods=d.get("methods", cls.methods), maxiter=d.get("maxiter", cls.maxiter),
                   output=d.get("output", f"study_output/{d.get('name', default_name)}"),
                   quick=quick, limits=limits)

    @classmethod
    def from_toml(cls, path: str | Path,
                  overrides: list[str] | tuple[str, ...] = ()) -> Study:
        """Read and validate a study file (see :meth:`from_dict`)."""
        return load_study(path, overrides)


def load_study(path: str | Path, overrides: list[str] | tuple[str, ...] = (),
               limits: Any = None) -> Study:
    """Read a study TOML file.

    Raises
    ------
    ConfigError
        If the file is missing, is not TOML, or fails validation.
    """
    p = Path(path)
    try:
        missing = not p.exists()
    except OSError:  # e.g. a name too long: read_toml says so
        missing = False
    if missing:
        raise ConfigError(f"study file {str(p)!r} does not exist; give the path of a .toml file")
    d = read_toml(p, "study file")
    return Study.from_dict(d, root=p.parent, default_name=p.stem, overrides=overrides,
                           limits=limits)


def _setters(sweep: dict, variants: Any, calibrate: Any) -> dict[str, str]:
    """The scenario keys the study itself sets: key -> what sets it, in which cases."""
    out: dict[str, str] = {}
    for key in sweep:
        values = sweep[key] if isinstance(sweep[key], list | tuple) else [sweep[key]]
        out.setdefault(str(key), f"the sweep ({key} = {list(values)!r}) sets it in every case")
    for name, over in (variants.items() if isinstance(variants, dict) else ()):
        for key in (over if isinstance(over, dict) else ()):
            out.setdefault(str(key), f"variant {name!r} ([variants.{name}]) sets it in every "
                                     f"case of that variant")
    if isinstance(calibrate, dict) and isinstance(calibrate.get("key"), str):
        out.setdefault(calibrate["key"], "the calibration ([calibrate] key) sets it in every "
                                         "case")
    return out


def _check_setters(sweep: dict, variants: dict, calibrate: dict | None) -> None:
    """No scenario key is set by two of the sweep, a variant and the calibration.

    Each sets its keys in every case it applies to, so a key set twice would get one
    of two values silently (or, sweep and variant, a case with two values of it).
    """
    for name, over in variants.items():
        for key in over:
            if key in sweep:
                raise ConfigError(
                    f"variant {name!r} sets {key}, which the sweep also sets ({key} = "
                    f"{list(sweep[key])!r}); a case would get two values of it: drop {key} "
                    f"from [variants.{name}] or from [sweep]"
                )
    if calibrate:
        key = calibrate["key"]
        by = [f"the sweep ({key} = {list(sweep[key])!r})"] if key in sweep else []
        by += [f"variant {n!r}" for n, over in variants.items() if key in over]
        if by:
            raise ConfigError(
                f"calibrate key {key!r} is also set by {', '.join(by)}; the calibration "
                f"replaces {key} in every case, so those values would be ignored: drop it "
                f"there or calibrate another key"
            )


def _check_overrides(overrides, sweep: Any, variants: Any, calibrate: Any) -> None:
    """A command-line override must not set a key the study sets in every case."""
    setters = _setters(sweep if isinstance(sweep, dict) else {}, variants, calibrate)
    for item in overrides or ():
        key = str(item).split("=", 1)[0].strip()
        if key in setters:
            raise ConfigError(
                f"override {item!r} sets {key}, but {setters[key]}, so the override would be "
                f"ignored: drop it, or change {key} in the study file"
            )


def _base_scenario(table: dict[str, Any], quick: bool) -> Scenario:
    # from_dict first, so that unknown keys and wrong types get the ConfigError
    # wording even when quick defaults are layered underneath.
    sc = Scenario.from_dict(table)
    if not quick:
        return sc
    full, small = Scenario().to_dict(), Scenario.quick().to_dict()
    reduced = {k: v for k, v in small.items() if v != full[k]}
    return Scenario.from_dict({**reduced, **table})


def _check_size(study: Study) -> None:
    """The study's records and their scheduling fit the limits (before any point is built)."""

    limits = study.limits or resources.Limits.default()
    n = study.n_cases
    memory = n * resources.BYTES_PER_CASE
    work = n * resources.NS_TASK
    if memory > limits.memory_bytes or work > limits.work:
        what = (f"records of about {memory / resources.GB:.3g} GB, above the memory limit of "
                f"{limits.memory_bytes / resources.GB:.3g} GB ({limits.memory_source})"
                if memory > limits.memory_bytes else
                f"a scheduling overhead of about {work:.3g} operations alone, above the work "
                f"limit of {limits.work:.3g}")
        option = "--max-memory-gb" if memory > limits.memory_bytes else "--max-work"
        raise ResourceError(
            f"the study has {n} cases (sweep: {study.sweep_text()}), with {what}; shorten "
            f"the sweep or split it into several studies, or raise the limit with {option}"
        )
