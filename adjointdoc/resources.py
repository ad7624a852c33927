"""Peak memory and work of a run, a study or an evaluation, estimated before anything is allocated.

One estimator serves every entry point that computes: :func:`estimate_run` (the
DOC optimisation of ``adjointdoc run``), :func:`estimate_case` (one case of a
study, by method), :func:`estimate_study` (every case of a study, plus its
bookkeeping) and :func:`estimate_evaluation` (the P_t of a stored solution).
Each returns an :class:`Estimate`: a list of memory items (bytes, summed as if
alive together, so the total is an upper estimate of the peak) and of work items.
A work item counts what the code loops over (cell updates, FFT butterflies,
kernel samples, Dask tasks, ...) and carries the measured cost of one of them in
ns; work is reported in *operations* of one nanosecond of one core, so that cell
updates and FFTs add up and the total is also the estimated time.

:func:`check` compares an estimate with :class:`Limits` (by default a fraction
of the machine's memory and :data:`DEFAULT_MAX_WORK` operations) and raises
:class:`~adjointdoc.errors.ResourceError` naming the key that drives the cost,
the estimate, the limit and the option that raises it (``--max-memory-gb``,
``--max-work``). Nothing here imports the numerical modules, so the check costs
microseconds and runs before any array exists.

The key that drives the cost is found by asking, for every scenario key that
differs from its default, what the estimate would be with that key back at its
default: the key whose default removes the most is named.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

from adjointdoc.errors import ResourceError, ValidationError
from adjointdoc.methods import COSTS, get_method

__all__ = [
    "DEFAULT_MAX_WORK",
    "MEMORY_FRACTION",
    "OPTIMISER_CONTROL_VECTORS",
    "Item",
    "Estimate",
    "Limits",
    "estimate_run",
    "estimate_case",
    "estimate_evaluation",
    "estimate_study",
    "StudyEstimate",
    "COST_KEYS",
    "check",
    "describe_seconds",
]

GB = 1e9
#: share of the machine's memory (or of the cgroup / address-space limit) a run may plan to use
MEMORY_FRACTION = 0.5
#: default bound of the work of one command, operations of 1 ns (about 28 core-hours)
DEFAULT_MAX_WORK = 1e14
#: address space the interpreter and the numerical libraries take before any array
#: (measured: about 0.65 GB of VmSize with NumPy, SciPy, Numba, xarray and netCDF4 loaded)
LIBRARY_ADDRESS_SPACE = 1.0e9
#: L-BFGS curvature pairs kept by the default optimiser
LBFGS_MEMORY = 10
#: Anderson residuals kept by the forward-backward sweep
ANDERSON_MEMORY = 5
#: Control-sized float64 vectors each optimiser keeps alive. This is the one table to
#: change when an optimiser's storage changes.
#:
#: * ``projected_lbfgs``: the 2 m curvature pairs, the iterate, trial, derivatives,
#:   direction, the pair being formed and the two-loop's work vector (12);
#: * ``fbsm``: the 2 x 5 Anderson controls and residuals, their difference stacks
#:   (another 2 x 5) and about 12 work vectors;
#: * ``projected_gradient``: iterate, trial, derivatives and differences (10);
#: * ``lbfgsb`` (scipy): its work array (2 m + 5 vectors), its copies of the bounds
#:   (which scipy keeps in several forms: 16 vectors' worth) and about 6 copies of the
#:   iterate and the derivative (measured with tracemalloc).
OPTIMISER_CONTROL_VECTORS = {
    "projected_lbfgs": 2 * LBFGS_MEMORY + 12,
    "fbsm": 4 * ANDERSON_MEMORY + 12,
    "projected_gradient": 10,
    "lbfgsb": 2 * LBFGS_MEMORY + 5 + 16 + 6,
}
#: Evaluations of J and dJ/du per optimiser iteration (line searches included); the
#: sweep adds a forward solve for the effort curvature and rejected extrapolations.
EVALUATIONS_PER_ITERATION = {"projected_lbfgs": 1.1, "lbfgsb": 1.5,
                             "projected_gradient": 1.5, "fbsm": 1.6}
#: Coarse-to-fine continuation: each level has a quarter of the next one's cells, so
#: the levels together cost at most 4/3 of the finest at the same iteration limit.
CONTINUATION_WORK = 4.0 / 3.0
#: bytes the study client keeps per case (the case record with its full scenario
#: dict, the result record, the Dask future and the merged arrays)
BYTES_PER_CASE = 12_000
#: memory of one Dask worker process before it runs a case
WORKER_BYTES = 0.25 * GB

# Cost per operation, ns, measured with benchmarks-style minimum-of-repeats timings on
# the shared 2-core development machine (load about 2): forward transport per cell and
# stage, the backward sweep as a multiple of the forward one (recomputation of the
# substeps included), FFTs per N log2 N, and the detection and set-up loops.
NS_CELL_STAGE = {"donor": 1.5, "muscl": 4.5}
BACKWARD_FACTOR = {"donor": 4.4, "muscl": 7.6}
NS_FFT = 0.75
NS_CORRELATE = 2.4
NS_DETECTION = 1.0  # per cell and (gamma + 13): the Poisson tail loop
NS_KERNEL_SAMPLE = 20.0
NS_MIXTURE_CELL = 8.0
NS_MIXTURE_COMPONENT = 1.0e5  # Python overhead of one component's set-up
NS_EIGEN = 1.7  # the Gauss-Legendre nodes: an n_speeds x n_speeds eigenproblem, n^3
NS_SIMPLE = 1.0
NS_OPTIMISER = 10.0  # per control value and stored vector, per evaluation (scipy's setulb)

_F8, _C16 = 8.0, 16.0


# ================================================================= results
@dataclass(frozen=True)
class Item:
    """One memory or work item of an estimate.

    Parameters
    ----------
    what : str
        Human description, with its sizes.
    amount : float
        Bytes (memory) or operations (work); may be ``inf`` for sizes beyond a double.
    keys : tuple of str
        Scenario keys (or options such as ``maxiter``) the item grows with.
    ns : float
        Cost of one counted unit in ns (work items only); the item's operations are
        ``amount * ns``.
    """

    what: str
    amount: float
    keys: tuple[str, ...] = ()
    ns: float = 1.0

    @property
    def operations(self) -> float:
        """Work of the item, operations of 1 ns (``amount * ns``)."""
        return self.amount * self.ns


@dataclass(frozen=True)
class Estimate:
    """Memory and work items of one command (see the module docstring)."""

    memory: tuple[Item, ...]
    work: tuple[Item, ...]
    label: str = "the run"

    @property
    def memory_bytes(self) -> float:
        """Upper estimate of the peak memory, bytes (the sum of the memory items)."""
        return _total(i.amount for i in self.memory)

    @property
    def operations(self) -> float:
        """Total work, operations of 1 ns of one core."""
        return _total(i.operations for i in self.work)

    @property
    def seconds(self) -> float:
        """Estimated wall time on one core, s."""
        return self.operations * 1e-9

    def largest(self, kind: str) -> Item:
        """The largest memory (``kind="memory"``) or work item."""
        if kind == "memory":
            return max(self.memory, key=lambda i: i.amount)
        return max(self.work, key=lambda i: i.operations)


def _total(values) -> float:
    t = 0.0
    for v in values:
        t += v
    return t


# =================================================================== limits
def _read_int(path: str) -> float | None:
    try:
        with open(path) as f:
            text = f.read().strip()
    except OSError:
        return None
    return float(text) if text.isdigit() else None


def _physical_memory() -> tuple[float, str]:
    """Memory this process may use: the machine's, or a smaller cgroup limit."""
    try:
        mem = float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        source = f"this machine's {mem / GB:.3g} GB"
    except (ValueError, OSError, AttributeError):  # not POSIX
        mem, source = 8 * GB, "an assumed 8 GB"
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        cg = _read_int(path)
        if cg is not None and cg < mem:
            mem, source = cg, f"the container's memory limit of {cg / GB:.3g} GB"
    return mem, source


def _address_space() -> float | None:
    """The soft address-space limit (``ulimit -v``), bytes, or None."""
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    except (ImportError, OSError, ValueError):
        return None
    return None if soft == resource.RLIM_INFINITY else float(soft)


@dataclass(frozen=True)
class Limits:
    """Memory and work bounds of one command.

    Parameters
    ----------
    memory_bytes : float
        Largest planned peak memory, bytes.
    work : float
        Largest planned work, operations.
    memory_source : str
        Where the memory bound comes from, for the messages.
    """

    memory_bytes: float
    work: float = DEFAULT_MAX_WORK
    memory_source: str = "the given limit"

    @classmethod
    def default(cls, max_memory_gb: float | None = None,
                max_work: float | None = None) -> Limits:
        """Limits from the command-line options, or the machine's defaults.

        The default memory bound is :data:`MEMORY_FRACTION` of the machine's memory
        (or of a smaller container limit), and never more than the address-space
        limit (``ulimit -v``) left after :data:`LIBRARY_ADDRESS_SPACE`.

        Raises
        ------
        ValidationError
            If an option is not a positive finite number.
        """
        for name, v in (("--max-memory-gb", max_memory_gb), ("--max-work", max_work)):
            if v is not None and not (isinstance(v, int | float) and not isinstance(v, bool)
                                      and math.isfinite(v) and v > 0):
                example = "16" if name == "--max-memory-gb" else f"{DEFAULT_MAX_WORK:.0e}"
                raise ValidationError(
                    f"{name} {v!r} must be a positive finite number (e.g. {name} {example})"
                )
        work = DEFAULT_MAX_WORK if max_work is None else float(max_work)
        if max_memory_gb is not None:
            return cls(float(max_memory_gb) * GB, work, "--max-memory-gb")
        mem, source = _physical_memory()
        limit, text = MEMORY_FRACTION * mem, f"{MEMORY_FRACTION:g} of {source}"
        vm = _address_space()
        if vm is not None:
            room = MEMORY_FRACTION * max(0.0, vm - LIBRARY_ADDRESS_SPACE)
            if room < limit:
                limit = room
                text = (f"{MEMORY_FRACTION:g} of the address-space limit (ulimit -v) of "
                        f"{vm / GB:.3g} GB less {LIBRARY_ADDRESS_SPACE / GB:g} GB for the "
                        f"libraries")
        return cls(limit, work, text)


# ================================================================ the model
def _ceil(x: float) -> float:
    return math.ceil(x) if math.isfinite(x) else math.inf


def _log2(n: float) -> float:
    return math.log2(n) if 1 < n < math.inf else (math.inf if n == math.inf else 1.0)


class _Sizes:
    """Every size the solvers allocate or loop over, as floats (``inf`` past a double)."""

    def __init__(self, d: dict[str, Any]):
        f = {k: float(v) for k, v in d.items() if isinstance(v, int | float)
             and not isinstance(v, bool)}
        self.nx, self.ny = f["nx"], f["ny"]
        self.C = self.nx * self.ny
        dx, dy = f["Lx"] / self.nx, f["Ly"] / self.ny
        self.dt = f["interval_minutes"] / 60.0
        self.K = max(1.0, math.floor(f["horizon_hours"] / self.dt + 0.5))
        scheme = d.get("scheme", "muscl")
        self.scheme = scheme if scheme in NS_CELL_STAGE else "muscl"
        limit = 0.5 if self.scheme == "muscl" else 1.0
        # the CFL substeps of TransportProblem.substeps (cfl = 0.9 of the positivity limit)
        speed = f.get("u_max_kmh", 0.0)  # an evaluation has no transport: one "substep"
        self.s = max(1.0, _ceil(self.dt * speed * (1 / dx + 1 / dy) / (0.9 * limit)))
        self.stages = 2.0 if d.get("stepper", "ssprk2") == "ssprk2" else 1.0
        self.M = max(1.0, math.floor(f["window_hours"] / self.dt + 0.5))
        stride = f.get("window_stride_intervals", 0.0) or self.M
        if "n_windows" in f:
            self.W = f["n_windows"]
        else:
            self.W = max(1.0, math.floor(max(0.0, self.K - self.M) / stride) + 1)
        self.nh, self.nv = f["n_headings"], f["n_speeds"]
        self.S2 = f["kernel_supersample"] ** 2
        self.p, self.z = f.get("heading_modes", 1.0), f.get("n_components", 1.0)
        self.gamma = f["gamma"]
        r, L = f["sensor_range_km"], f["speed_max_kmh"] * self.dt * self.M
        # kernel extents before clipping to the grid (the rasterisation's arrays)
        self.kernel_cells = ((L + 2 * r) / dx + 2) * ((L + 2 * r) / dy + 2)
        ext_x = min(self.nx - 1, (L + r) / dx + 1)
        ext_y = min(self.ny - 1, (L + r) / dy + 1)
        self.N = (self.ny + ext_y) * (self.nx + ext_x)  # padded FFT domain
        self.Fx = (self.ny + ext_y) * ((self.nx + ext_x) / 2 + 1)
        self.half = self.nh / 2 * self.nv  # kernels stored: headings j < n_headings / 2
        self.effort = f.get("control_effort", 0.0) > 0


def _model_items(z: _Sizes) -> tuple[list[Item], list[Item]]:
    """The target model: heading PDF, speed nodes, kernels and their spectra."""
    kern = ("n_headings", "n_speeds", "window_hours", "speed_max_kmh", "sensor_range_km",
            "nx", "ny", "Lx", "Ly")
    mem = [
        Item(f"heading model ({z.W:.4g} windows x {z.p:.4g} modes x {z.nh:.4g} headings)",
             4 * _F8 * z.W * z.p * z.nh, ("heading_modes", "n_headings", "horizon_hours")),
        Item(f"speed quadrature ({z.nv:.4g} x {z.nv:.4g} eigenproblem)",
             3 * _F8 * z.nv**2, ("n_speeds",)),
        Item(f"kernel spectra ({z.half:.4g} kernels x {z.M:.4g} pieces x {z.Fx:.4g} "
             f"frequencies, complex)", _C16 * z.half * z.M * z.Fx + _F8 * z.M * z.N, kern),
        Item(f"rasterised kernels ({z.half:.4g} kernels x {z.M:.4g} pieces x "
             f"{z.kernel_cells:.4g} cells)", _F8 * z.half * z.M * z.kernel_cells, kern),
        Item(f"kernel rasterisation ({z.kernel_cells:.4g} cells x {z.S2:.4g} sub-samples)",
             48.0 * z.kernel_cells * z.S2 + 48.0 * z.S2, (*kern, "kernel_supersample")),
    ]
    work = [
        Item("heading model", z.W * z.p * z.nh, ("heading_modes", "n_headings"), NS_SIMPLE),
        Item(f"speed quadrature ({z.nv:.4g}^3)", z.nv**3, ("n_speeds",), NS_EIGEN),
        Item(f"kernel rasterisation ({z.half:.4g} kernels x {z.kernel_cells:.4g} cells x "
             f"{z.S2:.4g} sub-samples)", z.half * z.kernel_cells * z.S2,
             (*kern, "kernel_supersample"), NS_KERNEL_SAMPLE),
        Item(f"kernel FFTs ({z.half * z.M:.4g} of {z.N:.4g} points)",
             z.half * z.M * z.N * _log2(z.N), kern, NS_FFT),
    ]
    return mem, work


def _detection_items(z: _Sizes, evaluations: float, gradient: bool,
                     keys: tuple[str, ...] = ()) -> tuple[list[Item], list[Item]]:
    """P_t (and its derivative) of a density series, ``evaluations`` times."""
    dkeys = ("nx", "ny", "horizon_hours", "n_headings", "n_speeds", "window_hours",
             "window_stride_intervals", *keys)
    g = 2.0 if gradient else 1.0
    mem = [Item(f"detection FFTs ({z.K:.4g} intervals x {z.N:.4g} padded cells)",
                g * _C16 * z.K * z.Fx + _F8 * z.K * z.N
                + 4 * _F8 * z.W * z.N + 4 * _C16 * z.W * z.Fx + 2 * _F8 * z.W * z.C, dkeys)]
    ffts = g * z.K + 2 * g * z.W * z.half
    work = [
        Item(f"detection FFTs ({evaluations:.4g} evaluations x {ffts:.4g} FFTs of "
             f"{z.N:.4g} points)", evaluations * ffts * z.N * _log2(z.N), dkeys, NS_FFT),
        Item(f"detection correlations ({evaluations:.4g} evaluations x {z.half:.4g} kernels "
             f"x {z.W:.4g} windows x {z.M:.4g} pieces x {z.Fx:.4g} frequencies)",
             evaluations * g * z.half * z.W * z.M * z.Fx, dkeys, NS_CORRELATE),
        Item(f"detection probabilities ({evaluations:.4g} evaluations x {2 * z.half:.4g} "
             f"kernels x {z.W:.4g} windows x {z.C:.4g} cells, gamma = {z.gamma:.4g})",
             evaluations * 2 * z.half * z.W * z.C * (z.gamma + 13), (*dkeys, "gamma"),
             NS_DETECTION),
    ]
    return mem, work


def _mixture_items(z: _Sizes) -> tuple[list[Item], list[Item]]:
    keys = ("n_components", "nx", "ny")
    mem = [Item(f"initial mixture ({z.z:.4g} components)", 4 * _F8 * z.z + 2 * _F8 * z.C, keys)]
    work = [Item(f"initial mixture ({z.z:.4g} components x {z.C:.4g} cells)",
                 z.z * z.C, keys, NS_MIXTURE_CELL),
            Item(f"initial mixture set-up ({z.z:.4g} components)", z.z, ("n_components",),
                 NS_MIXTURE_COMPONENT)]
    return mem, work


def _optimisation_items(z: _Sizes, method: str, maxiter: float
                        ) -> tuple[list[Item], list[Item]]:
    """The transport, the adjoint and the optimiser of a DOC run."""
    tkeys = ("nx", "ny", "horizon_hours", "interval_minutes", "u_max_kmh", "Lx", "Ly")
    KC = z.K * z.C
    nvec = OPTIMISER_CONTROL_VECTORS.get(method, OPTIMISER_CONTROL_VECTORS["lbfgsb"])
    mem = [
        Item(f"density path and its derivatives (3 x {z.K + 1:.4g} levels x {z.ny:.4g} x "
             f"{z.nx:.4g} cells)", 3 * _F8 * (z.K + 1) * z.C, ("horizon_hours", "nx", "ny")),
        Item(f"control derivatives (2 x {z.K:.4g} x 2 x {z.ny:.4g} x {z.nx:.4g})",
             2 * 2 * _F8 * KC, ("horizon_hours", "nx", "ny")),
        Item(f"backward-sweep substeps ({z.s:.4g} substeps x {z.C:.4g} cells)",
             _F8 * z.s * z.C, tkeys),
        Item(f"optimiser ({nvec} control vectors of {z.K:.4g} x 2 x "
             f"{z.ny:.4g} x {z.nx:.4g})", nvec * 2 * _F8 * KC,
             ("horizon_hours", "nx", "ny")),
        Item(f"evaluation temporaries (4 control-sized NumPy intermediates of {2 * KC:.4g})",
             4 * 2 * _F8 * KC, ("horizon_hours", "nx", "ny")),
        Item("solution dataset (density, costate, control, velocity)",
             2 * _F8 * (2 * (z.K + 1) * z.C + 4 * KC), ("horizon_hours", "nx", "ny")),
    ]
    if z.effort:
        mem.append(Item(f"control-effort term (14 x {z.K:.4g} x {z.C:.4g} face values)",
                        14 * _F8 * KC, ("horizon_hours", "nx", "ny", "control_effort")))
    ev = CONTINUATION_WORK * (1 + maxiter * EVALUATIONS_PER_ITERATION.get(method, 1.5))
    cells = ev * z.K * z.s * z.C * z.stages * (1 + BACKWARD_FACTOR[z.scheme])
    work = [Item(f"transport and adjoint ({ev:.4g} evaluations x {z.K:.4g} intervals x "
                 f"{z.s:.4g} substeps x {z.C:.4g} cells)", cells, (*tkeys, "maxiter"),
                 NS_CELL_STAGE[z.scheme]),
            Item(f"optimiser updates ({ev:.4g} evaluations x {nvec} "
                 f"vectors x {2 * KC:.4g} control values)",
                 ev * nvec * 2 * KC, ("horizon_hours", "nx", "ny",
                                                           "maxiter"), NS_OPTIMISER)]
    dmem, dwork = _detection_items(z, ev, True, ("maxiter",))
    return mem + dmem, work + dwork


# ============================================================== estimators
def _as_dict(scenario: Any) -> dict[str, Any]:
    return scenario.to_dict() if hasattr(scenario, "to_dict") else dict(scenario)


def estimate_run(scenario: Any, method: str = "projected_lbfgs", maxiter: int = 200) -> Estimate:
    """Peak memory and work of ``adjointdoc run`` (DOC by the adjoint method).

    Parameters
    ----------
    scenario : Scenario or dict
        A validated scenario (or its :meth:`~adjointdoc.scenario.Scenario.to_dict`).
    method : {"projected_lbfgs", "fbsm", "projected_gradient", "lbfgsb"}
    maxiter : int
        Iteration limit per continuation level (an upper bound: the solve stops
        on its tolerance).

    Returns
    -------
    Estimate
    """
    return estimate_case(scenario, "doc_adjoint", maxiter, optimiser=method)


def _nlp_items(z: _Sizes, it: float, unknowns_per_component: int
               ) -> tuple[list[Item], list[Item]]:
    """A knot NLP on the mixture: SLSQP's dense matrices and the mixture series."""
    # SLSQP on (2 or 3) z unknowns per knot (a knot every 12 intervals): dense n x n matrices
    n = unknowns_per_component * z.z * max(1.0, math.ceil(z.K / min(12.0, z.K)))
    ev = 1 + 1.5 * it
    mem, work = _detection_items(z, ev, True, ("maxiter",))
    mem = mem + [Item(f"mixture NLP ({n:.4g} unknowns, dense SLSQP matrices)",
                      4 * _F8 * n * n, ("n_components", "horizon_hours")),
                 Item(f"mixture series ({z.K:.4g} levels x {z.z:.4g} components)",
                      4 * _F8 * z.K * z.z * (z.nx + z.ny) + 4 * _F8 * z.K * z.C,
                      ("n_components", "horizon_hours", "nx", "ny"))]
    work = work + [Item(f"mixture NLP ({ev:.4g} iterations x {n:.4g}^3)", ev * n**3,
                        ("n_components", "horizon_hours", "maxiter"), NS_SIMPLE),
                   Item("mixture series and derivatives", 6 * ev * z.K * z.z * z.C,
                        ("n_components", "horizon_hours", "nx", "ny", "maxiter"), NS_SIMPLE)]
    return mem, work


def _cost_items(z: _Sizes, cost: str, it: float, optimiser: str
                ) -> tuple[list[Item], list[Item]]:
    """The items of one cost model of :data:`adjointdoc.methods.COSTS`."""
    if cost == "adjoint":
        return _optimisation_items(z, optimiser, it)
    if cost == "evaluation":
        return _detection_items(z, 1.0, False)
    if cost == "static":
        return _detection_items(z, 1 + 1.5 * it, True, ("maxiter",))
    if cost == "mixture":
        return _nlp_items(z, it, 3)
    if cost == "flyable":
        # the fixed-weight NLP (2 z unknowns per knot), then the path flown on the disk: an
        # upper estimate by one adjoint solve of the same iteration limit
        m1, w1 = _nlp_items(z, it, 2)
        m2, w2 = _optimisation_items(z, "projected_lbfgs", it)
        return m1 + m2, w1 + w2
    raise ValidationError(f"no cost model {cost!r}; allowed: {list(COSTS)}")


def estimate_case(scenario: Any, method: str, maxiter: int = 30, *,
                  optimiser: str | None = None) -> Estimate:
    """Peak memory and work of one study case by a registered method.

    The method's ``cost`` (:func:`adjointdoc.methods.register`) picks the cost
    model; ``optimiser`` overrides the optimiser of the ``adjoint`` model
    (default the method's own).
    """
    m = get_method(method)
    z = _Sizes(_as_dict(scenario))
    mem, work = _model_items(z)
    m2, w2 = _mixture_items(z)
    mem, work = mem + m2, work + w2
    m2, w2 = _cost_items(z, m.cost, float(maxiter), optimiser or m.optimiser)
    return Estimate(tuple(mem + m2), tuple(work + w2),
                    "the run" if method == "doc_adjoint" else f"the {method} case")


def estimate_evaluation(sizes: dict[str, Any]) -> Estimate:
    """Peak memory and work of evaluating P_t (both forms) of a stored solution.

    ``sizes`` holds scenario-named values read from the file (``nx``, ``ny``,
    ``Lx``, ``Ly``, ``interval_minutes``, ``horizon_hours``, ``window_hours``,
    ``n_windows``, ``n_headings``, ``n_speeds``, ``kernel_supersample``,
    ``gamma``, ``sensor_range_km``, ``speed_max_kmh``, ``u_max_kmh``).
    """
    z = _Sizes(sizes)
    mem, work = _model_items(z)
    m2, w2 = _detection_items(z, 2.0, False)
    return Estimate(tuple(mem + m2), tuple(work + w2), "the evaluation")


#: the scenario keys the cost model reads; two cases that agree on them cost the same
COST_KEYS = ("nx", "ny", "Lx", "Ly", "interval_minutes", "horizon_hours", "u_max_kmh",
             "scheme", "stepper", "window_hours", "window_stride_intervals", "n_headings",
             "n_speeds", "kernel_supersample", "heading_modes", "n_components", "gamma",
             "sensor_range_km", "speed_max_kmh", "control_effort")
#: client and scheduler time per Dask task, ns (the scheduler's per-task overhead)
NS_TASK = 1.0e6


@dataclass(frozen=True)
class StudyEstimate:
    """An :class:`Estimate` of a whole study and its plan.

    Attributes
    ----------
    estimate : Estimate
        Memory of the client plus the concurrent workers, work of every case.
    n_cases, n_todo, workers : int
        Cases in the study, cases to compute, worker processes used at once.
    worst_memory, worst_work : tuple of (Estimate, dict)
        The case that needs the most memory and the one that needs the most work,
        each with its scenario (dict) and, under ``"point"``, its sweep point and method.
    """

    estimate: Estimate
    n_cases: int
    n_todo: int
    workers: int
    worst_memory: tuple = ()
    worst_work: tuple = ()

    @property
    def seconds(self) -> float:
        """Estimated wall time with ``workers`` processes, s."""
        return self.estimate.seconds / self.workers


def estimate_study(groups, n_cases: int, maxiter: int, workers: int, *, local: bool = True,
                   sweep_text: str = "") -> StudyEstimate:
    """Memory and work of the cases to compute and of the study's bookkeeping.

    Parameters
    ----------
    groups : iterable of (dict, str, int, dict)
        ``(scenario, method, count, point)``: ``count`` cases of that scenario and
        method are to be computed (cases that differ only in keys outside
        :data:`COST_KEYS` cost the same and may share one group).
    n_cases : int
        All cases of the study (the client keeps a record of each).
    maxiter : int
    workers : int
        Processes that run cases at once.
    local : bool
        Whether the workers run on this machine (their memory then counts here).
    sweep_text : str
        The sweep, for the messages (``"n_agents (1000 values) x gamma (1000 values)"``).
    """
    ops, n_todo = 0.0, 0
    worst_m: tuple = ()
    worst_w: tuple = ()
    seen: dict[tuple, Estimate] = {}
    for scenario, method, count, point in groups:
        key = (method, *(scenario.get(k) for k in COST_KEYS))
        e = seen.get(key)
        if e is None:
            e = seen[key] = estimate_case(scenario, method, maxiter)
        ops += count * e.operations
        n_todo += count
        if not worst_m or e.memory_bytes > worst_m[0].memory_bytes:
            worst_m = (e, {**scenario, "point": {**point, "method": method}})
        if not worst_w or e.operations > worst_w[0].operations:
            worst_w = (e, {**scenario, "point": {**point, "method": method}})
    at_once = max(1, min(workers, n_todo))
    sweep = f": {sweep_text}" if sweep_text else ""
    mem = [Item(f"study records ({n_cases} cases{sweep})", BYTES_PER_CASE * n_cases,
                ("sweep",))]
    if worst_m and local:
        mem.append(Item(f"{at_once} worker processes at once, each with {worst_m[0].label} "
                        f"({_gb(worst_m[0].memory_bytes)})",
                        at_once * (worst_m[0].memory_bytes + WORKER_BYTES), ("--workers",)))
    work = [Item(f"{n_todo} cases to compute{sweep}", ops, ("sweep", "maxiter"), 1.0),
            Item(f"Dask scheduling of {n_todo} tasks", n_todo, ("sweep",), NS_TASK)]
    est = Estimate(tuple(mem), tuple(work), "the study")
    return StudyEstimate(est, n_cases, n_todo, at_once, worst_m, worst_w)


# ==================================================================== check
def describe_seconds(s: float) -> str:
    """``"about 3 min"``-style text of a duration."""
    if not math.isfinite(s):
        return "forever"
    for unit, size in (("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if s >= 2 * size:
            return f"about {s / size:.3g} {unit}"
    return f"about {s:.2g} s"


def _gb(b: float) -> str:
    return f"{b / GB:.3g} GB" if math.isfinite(b) else "more than a double can count"


def _driver(kind: str, scenario: dict[str, Any] | None, estimate_of, base: float,
            options: dict[str, tuple[Any, Any]]) -> tuple[str, str]:
    """The scenario key (or option) whose default removes the most cost, and its text."""
    from adjointdoc.scenario import Scenario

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
        return "", ""
    cost, k, v, dv = best
    amount = _gb(cost) if kind == "memory" else f"{cost:.2g} operations"
    return k, f"{k}={v!r} drives it (at {dv!r} it would need {amount})"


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
    sc = None if scenario is None else _as_dict(scenario)
    for kind in ("memory", "work"):
        if kind == "memory":
            value, limit = estimate.memory_bytes, limits.memory_bytes
        else:
            value, limit = estimate.operations, limits.work
        if value <= limit:
            continue
        item = estimate.largest(kind)
        key, drive = "", ""
        if estimate_of is not None:
            def cost(d, opts, kind=kind):
                e = estimate_of(d, opts)
                return e.memory_bytes if kind == "memory" else e.operations

            key, drive = _driver(kind, sc, cost, value, options or {})
        if kind == "memory":
            need = (f"{estimate.label} would need about {_gb(value)} of memory (largest item: "
                    f"{item.what}), above the limit of {_gb(limit)} ({limits.memory_source})")
            raise_with = f"--max-memory-gb {value / GB * 1.1:.3g}" \
                if math.isfinite(value) else "--max-memory-gb"
        else:
            need = (f"{estimate.label} would take about {value:.3g} operations "
                    f"({describe_seconds(estimate.seconds)} on one core; largest item: "
                    f"{item.what}), above the work limit of {limit:.3g} operations")
            raise_with = f"--max-work {value * 1.1:.2g}" if math.isfinite(value) \
                else "--max-work"
        lower = f"lower {key}" if key else f"reduce {', '.join(item.keys) or 'the sizes'}"
        drive = f"; {drive}" if drive else ""
        raise ResourceError(
            f"{need}{drive}: {lower}{fix}, or raise the limit with {raise_with} if the "
            f"machine can afford it"
        )
