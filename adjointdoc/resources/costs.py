"""The cost model: the measured cost of one operation of each piece, the sizes a
scenario implies, and the memory and work items of transport, detection, the
mixture and each optimiser.
"""

from __future__ import annotations

import math
from typing import Any

import scipy.fft as sfft

from adjointdoc.detection import SPECTRA_BYTES, pairs_per_chunk
from adjointdoc.errors import ValidationError
from adjointdoc.methods import COSTS
from adjointdoc.resources.limits import GB, Item

__all__ = ["OPTIMISER_CONTROL_VECTORS", "DEPLOYMENT_VECTORS"]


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
#: * ``joint`` (the joint solve of deployment and control): iterate, trial, derivatives,
#:   scaled gradient, step and gradient change for each of the two iterates, and the
#:   projection's work vectors (12).
OPTIMISER_CONTROL_VECTORS = {
    "projected_lbfgs": 2 * LBFGS_MEMORY + 12,
    "joint": 12,
    "fbsm": 4 * ANDERSON_MEMORY + 12,
    "projected_gradient": 10,
    "lbfgsb": 2 * LBFGS_MEMORY + 5 + 16 + 6,
}
#: Evaluations of J and dJ/du per optimiser iteration (line searches included); the
#: sweep adds a forward solve for the effort curvature and rejected extrapolations.
#: The joint solve evaluates J at each trial of its backtracking and then J with both
#: derivatives at the accepted point: counted as two full evaluations and a tenth more
#: for the halvings (an upper estimate, a trial needs no backward sweep).
EVALUATIONS_PER_ITERATION = {"projected_lbfgs": 1.1, "lbfgsb": 1.5,
                             "projected_gradient": 1.5, "fbsm": 1.6, "joint": 2.2}
#: density-sized float64 vectors of the joint solve's deployment: its logits, density,
#: trial, derivatives, scaled gradient, step and gradient change, and the softmax's
#: temporaries
DEPLOYMENT_VECTORS = 12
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
#: the distinct-sensor coverage's frequency loops per piece: twice the products of the
#: piece sum's (the density and the along-track flux), with its window rows
FRONT_CORRELATE_FACTOR = 2.2
NS_DETECTION = 1.0  # per cell and (gamma + 13): the Poisson tail loop
NS_KERNEL_SAMPLE = 20.0
NS_MIXTURE_CELL = 8.0
NS_MIXTURE_COMPONENT = 1.0e5  # Python overhead of one component's set-up
NS_EIGEN = 1.7  # the Gauss-Legendre nodes: an n_speeds x n_speeds eigenproblem, n^3
NS_SIMPLE = 1.0
NS_OPTIMISER = 10.0  # per control value and stored vector, per evaluation (scipy's setulb)

_F8, _C16 = 8.0, 16.0


# ================================================================ the model
def _ceil(x: float) -> float:
    return math.ceil(x) if math.isfinite(x) else math.inf


def _fast_len(n: float) -> float:
    """scipy.fft's fast real-transform length at or above n (n itself past 2^40 cells)."""
    return float(sfft.next_fast_len(math.ceil(n), real=True)) if 1 <= n < 2.0**40 else n


def _log2(n: float) -> float:
    return math.log2(n) if 1 < n < math.inf else (math.inf if n == math.inf else 1.0)


class Sizes:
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
        # the padded FFT domain, rounded up to the transform's fast length as the sweep does
        py, px = _fast_len(self.ny + ext_y), _fast_len(self.nx + ext_x)
        self.N = py * px
        self.Fx = py * (math.floor(px / 2) + 1 if math.isfinite(px) else px)
        self.half = self.nh / 2 * self.nv  # kernels stored: headings j < n_headings / 2
        self.effort = f.get("control_effort", 0.0) > 0
        # the distinct-sensor coverage: M + 3 kernel planes (pieces, caps, rectangle) and
        # three fields per interval, two window means and two caps per window
        self.front = d.get("coverage_model", "distinct") != "piece_sum"
        self.planes = self.M + 3 if self.front else self.M
        self.fields = 3 * self.K + 5 * self.W if self.front else self.K
        # the piece spectra are kept if they fit in the budget, else every sweep
        # transforms those of one chunk of heading pairs at a time (the sweep's rule)
        self.streamed = _C16 * self.half * self.planes * self.Fx > SPECTRA_BYTES
        # the kernels held: all of them, or one chunk of heading pairs
        self.spectra_kernels = (pairs_per_chunk(self.nh / 2, self.nv, self.W, self.K, self.Fx,
                                                _C16) * self.nv if self.streamed else self.half)
        # the coverage spectra of one chunk of heading pairs (all pairs for the distinct model,
        # up to the size of its field planes)
        J = self.nh / 2
        if self.front and not self.streamed:
            nj = max(1.0, min(J, math.floor(3 * self.K / (2 * self.nv * self.W))))
        else:
            nj = pairs_per_chunk(J, self.nv, self.W, self.K, self.Fx, _C16)
        self.chunk_bytes = _C16 * nj * 2 * self.nv * self.W * self.Fx


def model_items(z: Sizes) -> tuple[list[Item], list[Item]]:
    """The target model: heading PDF, speed nodes, kernels and their spectra."""
    kern = ("n_headings", "n_speeds", "window_hours", "speed_max_kmh", "sensor_range_km",
            "nx", "ny", "Lx", "Ly")
    mem = [
        Item(f"heading model ({z.W:.4g} windows x {z.p:.4g} modes x {z.nh:.4g} headings)",
             4 * _F8 * z.W * z.p * z.nh, ("heading_modes", "n_headings", "horizon_hours")),
        Item(f"speed quadrature ({z.nv:.4g} x {z.nv:.4g} eigenproblem)",
             3 * _F8 * z.nv**2, ("n_speeds",)),
        Item(f"kernel spectra ({z.spectra_kernels:.4g} kernels"
             f"{' (one chunk of heading pairs)' if z.streamed else ''} x {z.planes:.4g} pieces x "
             f"{z.Fx:.4g} frequencies, complex)",
             _C16 * z.spectra_kernels * z.planes * z.Fx + _F8 * z.planes * z.N, kern),
        Item(f"rasterised kernels ({z.half:.4g} kernels x {z.planes:.4g} pieces x "
             f"{z.kernel_cells:.4g} cells)", _F8 * z.half * z.planes * z.kernel_cells, kern),
        Item(f"kernel rasterisation ({z.kernel_cells:.4g} cells x {z.S2:.4g} sub-samples)",
             48.0 * z.kernel_cells * z.S2 + 48.0 * z.S2, (*kern, "kernel_supersample")),
    ]
    work = [
        Item("heading model", z.W * z.p * z.nh, ("heading_modes", "n_headings"), NS_SIMPLE),
        Item(f"speed quadrature ({z.nv:.4g}^3)", z.nv**3, ("n_speeds",), NS_EIGEN),
        Item(f"kernel rasterisation ({z.half:.4g} kernels x {z.kernel_cells:.4g} cells x "
             f"{z.S2:.4g} sub-samples)", z.half * z.kernel_cells * z.S2,
             (*kern, "kernel_supersample"), NS_KERNEL_SAMPLE),
        Item(f"kernel FFTs ({z.half * z.planes:.4g} of {z.N:.4g} points)",
             z.half * z.planes * z.N * _log2(z.N), kern, NS_FFT),
    ]
    return mem, work


def detection_items(z: Sizes, evaluations: float, gradient: bool,
                     keys: tuple[str, ...] = ()) -> tuple[list[Item], list[Item]]:
    """P_t (and its derivative) of a density series, ``evaluations`` times."""
    dkeys = ("nx", "ny", "horizon_hours", "n_headings", "n_speeds", "window_hours",
             "window_stride_intervals", *keys)
    g = 2.0 if gradient else 1.0
    mem = [Item(f"detection FFTs ({z.fields:.4g} fields x {z.N:.4g} padded cells)",
                g * _C16 * z.fields * z.Fx + _F8 * z.fields * z.N + z.chunk_bytes
                + 4 * _F8 * z.W * z.N + 4 * _C16 * z.W * z.Fx + 2 * _F8 * z.W * z.C, dkeys)]
    if z.front:  # the six fields of every interval and their derivatives, on the grid
        mem.append(Item(f"distinct-sensor fields (2 x 6 x {z.K:.4g} intervals x {z.C:.4g} "
                        f"cells)", 2 * 6 * _F8 * z.K * z.C, (*dkeys, "coverage_model")))
    ffts = g * z.fields + 2 * g * z.W * z.half
    if z.streamed:  # the kernel spectra, transformed again by every sweep
        ffts += z.half * z.planes
    work = [
        Item(f"detection FFTs ({evaluations:.4g} evaluations x {ffts:.4g} FFTs of "
             f"{z.N:.4g} points)", evaluations * ffts * z.N * _log2(z.N), dkeys, NS_FFT),
        Item(f"detection correlations ({evaluations:.4g} evaluations x {z.half:.4g} kernels "
             f"x {z.W:.4g} windows x {z.M:.4g} pieces x {z.Fx:.4g} frequencies)",
             evaluations * g * z.half * z.W * z.M * z.Fx
             * (FRONT_CORRELATE_FACTOR if z.front else 1.0), dkeys, NS_CORRELATE),
        Item(f"detection probabilities ({evaluations:.4g} evaluations x {2 * z.half:.4g} "
             f"kernels x {z.W:.4g} windows x {z.C:.4g} cells, gamma = {z.gamma:.4g})",
             evaluations * 2 * z.half * z.W * z.C * (z.gamma + 13), (*dkeys, "gamma"),
             NS_DETECTION),
    ]
    return mem, work


def mixture_items(z: Sizes) -> tuple[list[Item], list[Item]]:
    """Memory and work items of building the paper's mixture densities."""
    keys = ("n_components", "nx", "ny")
    mem = [Item(f"initial mixture ({z.z:.4g} components)", 4 * _F8 * z.z + 2 * _F8 * z.C, keys)]
    work = [Item(f"initial mixture ({z.z:.4g} components x {z.C:.4g} cells)",
                 z.z * z.C, keys, NS_MIXTURE_CELL),
            Item(f"initial mixture set-up ({z.z:.4g} components)", z.z, ("n_components",),
                 NS_MIXTURE_COMPONENT)]
    return mem, work


def _optimisation_items(z: Sizes, method: str, maxiter: float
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
    dmem, dwork = detection_items(z, ev, True, ("maxiter",))
    return mem + dmem, work + dwork


def _nlp_items(z: Sizes, it: float, unknowns_per_component: int
               ) -> tuple[list[Item], list[Item]]:
    """A knot NLP on the mixture: SLSQP's dense matrices and the mixture series."""
    # SLSQP on (2 or 3) z unknowns per knot (a knot every 12 intervals): dense n x n matrices
    n = unknowns_per_component * z.z * max(1.0, math.ceil(z.K / min(12.0, z.K)))
    ev = 1 + 1.5 * it
    mem, work = detection_items(z, ev, True, ("maxiter",))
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


def cost_items(z: Sizes, cost: str, it: float, optimiser: str
                ) -> tuple[list[Item], list[Item]]:
    """The items of one cost model of :data:`adjointdoc.methods.COSTS`."""
    if cost == "adjoint":
        return _optimisation_items(z, optimiser, it)
    if cost == "evaluation":
        return detection_items(z, 1.0, False)
    if cost == "static":
        return detection_items(z, 1 + 1.5 * it, True, ("maxiter",))
    if cost == "mixture":
        return _nlp_items(z, it, 3)
    if cost == "flyable":
        # the fixed-weight NLP (2 z unknowns per knot), then the path flown on the disk: an
        # upper estimate by one adjoint solve of the same iteration limit
        m1, w1 = _nlp_items(z, it, 2)
        m2, w2 = _optimisation_items(z, "projected_lbfgs", it)
        return m1 + m2, w1 + w2
    raise ValidationError(f"no cost model {cost!r}; allowed: {list(COSTS)}")


def initial_items(z: Sizes, initial: str, iterations: float, static_iterations: float,
                   joint_static_iterations: float) -> tuple[list[Item], list[Item]]:
    """The extra cost of a DOC solve's initial density (the scenario key ``initial``).

    ``"random"`` and ``"uniform"`` are mixtures (counted by :func:`mixture_items`);
    ``"static_optimum"`` adds one static solve of ``static_iterations`` per level;
    ``"joint"`` the static solve its joint solve starts from (of
    ``joint_static_iterations`` per level) and the deployment's vectors and updates
    (its transport, adjoint and detection are the ``"joint"`` optimiser's of
    :func:`_optimisation_items`); a file its read and checks.
    """
    keys = ("initial", "nx", "ny")
    if initial in ("random", "uniform"):
        return [], []
    if initial in ("static_optimum", "joint"):
        # the static solve runs before the DOC and frees its fields; its detection
        # memory is at most the DOC's (counted there), its work comes on top
        it = static_iterations if initial == "static_optimum" else joint_static_iterations
        _, work = detection_items(z, CONTINUATION_WORK * (1 + 1.5 * it), True,
                                   ("initial", "maxiter"))
        work = [Item(f"initial static optimum: {w.what}", w.amount, w.keys, w.ns)
                for w in work]
        if initial == "static_optimum":
            return [], work
        ev = CONTINUATION_WORK * (1 + iterations * EVALUATIONS_PER_ITERATION["joint"])
        mem = [Item(f"joint deployment ({DEPLOYMENT_VECTORS} density vectors of {z.ny:.4g} x "
                    f"{z.nx:.4g})", DEPLOYMENT_VECTORS * _F8 * z.C, keys)]
        work.append(Item(f"joint deployment updates ({ev:.4g} evaluations x "
                         f"{DEPLOYMENT_VECTORS} vectors of {z.C:.4g} cells)",
                         ev * DEPLOYMENT_VECTORS * z.C, (*keys, "maxiter"), NS_SIMPLE))
        return mem, work
    # a file: the density at its first time level, read and checked
    return ([Item(f"initial density file ({z.ny:.4g} x {z.nx:.4g} cells)", 3 * _F8 * z.C,
                  keys)],
            [Item(f"initial density file ({z.C:.4g} cells)", 4 * z.C, keys, NS_SIMPLE)])
