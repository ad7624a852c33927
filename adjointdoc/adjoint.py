"""Exact discrete adjoint of the transport solve and the reduced functional J(u).

The backward sweep is the transpose of the linearised forward solve, substep
by substep, so the derivative it returns is the exact derivative of the
discrete J (to round-off). Memory is O(K grid + s grid) at the least: the
forward pass keeps the density at the K + 1 interval boundaries, and the
backward sweep recomputes the s substeps of one interval at a time. Within
``ReducedFunctional(store_bytes=...)`` the forward also keeps the substep
states (and SSP-RK2 stages) of as many intervals as fit, and the sweep uses
them instead of recomputing: the same numbers, bit for bit, for less work.

Names: the *derivative* is the Euclidean dJ/du (one number per
control entry, what scipy and the Taylor test need); the *gradient* is its L2
Riesz representative, the derivative divided by ``cell_area * Dt``, which is
mesh independent and is what gets plotted.
"""

from __future__ import annotations

import sys

import numpy as np

from adjointdoc._kernels import transport as kt
from adjointdoc.errors import NumericalError, ShapeError, check_count
from adjointdoc.objectives import Objective
from adjointdoc.transport import TransportProblem

__all__ = ["backward_sweep", "ReducedFunctional"]


def backward_sweep(problem: TransportProblem, phi: np.ndarray, u: np.ndarray,
                   dJ_dphi: np.ndarray, *, frozen: bool | None = None,
                   keep_costate: bool = True, substeps: np.ndarray | None = None,
                   stages: np.ndarray | None = None, out: np.ndarray | None = None,
                   initial: np.ndarray | None = None):
    """Discrete costate and the transport part of dJ/du.

    Parameters
    ----------
    problem : TransportProblem
    phi : ndarray, shape (K + 1, ny, nx)
        Forward densities at the interval boundaries (from ``problem.forward``).
    u : ndarray, shape (K, 2, ny, nx)
    dJ_dphi : ndarray, shape (K + 1, ny, nx)
        Partial derivative of J with respect to every ``phi_k`` (the adjoint source).
    frozen : bool, optional
        Freeze the limiter in the adjoint (default: the discretisation's setting).
    keep_costate : bool
        If false, only two costate levels are kept (the derivative alone is wanted)
        and ``lam`` is returned as None.
    substeps, stages : ndarray, shape (m, s, ny, nx), optional
        The substep states (and SSP-RK2 stages) of the last m intervals, as
        written by ``problem.forward(..., substeps=, stages=)``; the other
        intervals are recomputed from ``phi``.
    out : ndarray, shape (K, 2, ny, nx), optional
        Written with ``du`` instead of a new array.
    initial : ndarray, shape (ny, nx), optional
        Written with ``lam_0 = dJ/dphi_0``, the derivative in the initial density
        (also without ``keep_costate``).

    Returns
    -------
    lam : ndarray, shape (K + 1, ny, nx), or None
        Discrete costate: ``lam_k`` is the total derivative dJ/dphi_k.
    du : ndarray, shape (K, 2, ny, nx)
        ``sum_k (d phi_{k+1} / d u_k)^T lam_{k+1}``, the transport part of dJ/du.

    Notes
    -----
    ``lam_K = dJ/dphi_K`` and ``lam_k = E_k^T lam_{k+1} + dJ/dphi_k``, where
    ``E_k`` is the Jacobian of the s substeps of interval k. The face-velocity
    cotangents accumulate over the substeps and map back to the cells with the
    transpose of the cell-to-face average (``faces_from_cells_adjoint``).

    With land the face velocities are ``o * A(u_k + w)`` (``o`` the 0/1 factors
    of ``problem.face_factors``), so the face cotangents are multiplied by ``o``
    before the transpose of the average: ``u_bar_k = A^T (o * a_bar_k)``. Every
    face of a land cell is closed, so ``du`` is exactly zero on land.
    """
    g = problem.grid
    K, s = problem.n_intervals, problem.substeps
    sch, lim, stp = problem.discretization.codes()
    if frozen is None:
        frozen = problem.discretization.frozen_limiter
    u_bar = np.empty(problem.control_shape) if out is None else out
    cx, cy = problem.dt / g.dx, problem.dt / g.dy
    # without keep_costate, levels k and k+1 alternate in a two-level ring
    lam = np.empty_like(phi) if keep_costate else np.empty((2,) + g.shape)
    depth = K + 1 if keep_costate else 2
    lam[K % depth] = dJ_dphi[K]
    first_sub = problem._stored_from(substeps, "substeps")
    first_stage = problem._stored_from(stages, "stages")
    store = np.empty((s,) + g.shape) if (s > 1 and first_sub > 0) else None
    rk2 = stp == kt.SSPRK2
    # an interval recomputed here keeps its SSP-RK2 stages for the pull-back, which
    # would otherwise compute each of them a second time
    stage_scratch = np.empty_like(store) if (store is not None and rk2) else None
    empty = np.empty((0,) + g.shape)
    scratch = np.empty(g.shape)
    if problem.parallel:
        fwd, bwd = kt.advance_threaded, kt.advance_adjoint_threaded
    else:
        fwd, bwd = kt.advance, kt.advance_adjoint
    ax, ay = np.empty((g.ny, g.nx + 1)), np.empty((g.ny + 1, g.nx))
    ax_bar, ay_bar = np.zeros_like(ax), np.zeros_like(ay)
    # one donor Euler substep per interval, no drift: the faces, the pull-back and
    # the faces' transpose run as one fused pass (half the memory traffic); the fused
    # kernel knows no closed faces, so a land mask takes the face-by-face pass
    factors = problem.face_factors
    fused = (s == 1 and sch == kt.DONOR and stp == kt.EULER and problem.drift is None
             and factors is None)
    step_cells = (kt.donor_step_adjoint_cells_parallel if problem.parallel
                  else kt.donor_step_adjoint_cells)
    weight = 0.25 if rk2 else 0.5
    for k in range(K - 1, -1, -1):
        if fused:
            total = step_cells(phi[k], np.ascontiguousarray(u[k]), lam[(k + 1) % depth], cx,
                               cy, lam[k % depth], u_bar[k], dJ_dphi[k])
            if not np.isfinite(total):
                raise _not_finite(problem, k)
            continue
        problem.faces_at(u, k, ax, ay)
        stg = stages[k - first_stage] if k >= first_stage else empty
        if k >= first_sub:
            sub = substeps[k - first_sub]  # kept by the forward pass
        elif s == 1:
            # the interval's only substep starts from the stored boundary state
            sub = phi[k : k + 1]
        else:
            if k < first_stage and stage_scratch is not None:
                stg = stage_scratch
            fwd(phi[k], ax, ay, cx, cy, s, sch, lim, stp, scratch, store, stg)
            sub = store
        # lam_k = E_k^T lam_{k+1} + dJ/dphi_k, the source added in the kernel's last write
        # fresh: the first pull-back writes the face cotangents (no zeroing pass); the
        # wall entries, which it leaves alone, are never read
        # SSP-RK2 leaves the face cotangents doubled (halve=False) and the face
        # transpose takes the 1/2 with its own: two passes fewer, the same numbers
        bwd(sub, ax, ay, lam[(k + 1) % depth], cx, cy, sch, lim, stp, bool(frozen),
            lam[k % depth], ax_bar, ay_bar, stg, dJ_dphi[k], True, not rk2)
        if factors is not None:
            # the chain rule through a = o * A(u + w): a closed face passes nothing back
            ax_bar *= factors[0]
            ay_bar *= factors[1]
        # a NaN or inf in lam_{k+1} reaches every face cotangent it touches and so
        # u_bar[k]: the checksum of the face transpose catches both, at no extra pass
        if not np.isfinite(kt.faces_from_cells_adjoint(ax_bar, ay_bar, u_bar[k], weight)):
            raise _not_finite(problem, k)
    if not np.isfinite(lam[0].sum()):  # lam_0 reaches no u_bar: check it on its own
        raise NumericalError("the backward sweep produced NaN or inf in the costate at t = 0; "
                             "the objective's derivative in phi_0 is not finite")
    if initial is not None:
        initial[...] = lam[0]
    return (lam if keep_costate else None), u_bar


def _not_finite(problem: TransportProblem, k: int) -> NumericalError:
    return NumericalError(
        f"the backward sweep produced NaN or inf in interval {k} (t = "
        f"{k * problem.interval:.4g} h); the objective's derivative is not finite there")


#: default memory (bytes) a ReducedFunctional may keep substep states in
STORE_BYTES = 128 * 2**20


class ReducedFunctional:
    """``J(u) = objective(phi(u), u)`` with phi from the transport solve.

    Parameters
    ----------
    problem : TransportProblem
    phi0 : ndarray, shape (ny, nx)
        Initial density.
    objective : Objective
    store_bytes : int
        Memory the forward pass of :meth:`value_and_derivative` may use to keep
        the substep states (and the SSP-RK2 stages) for the backward sweep, which
        then need not recompute them. Intervals that do not fit are recomputed;
        0 recomputes all of them and keeps the memory at O(K grid + s grid).

    Notes
    -----
    The last forward solve is cached, so ``value`` followed by ``derivative``
    at the same control costs one forward and one backward sweep.

    The arrays of one call (the density path, the derivative, the kept
    substeps) are reused by the next call unless the caller still holds a
    reference to them, so a caller that keeps a returned array keeps its values.

    With a land mask on the problem the controls of land cells are not
    variables (they are fixed at zero and reach no open face): the derivative is
    zero on land, also where an objective's own ``dJ/du`` is not.
    """

    def __init__(self, problem: TransportProblem, phi0: np.ndarray, objective: Objective, *,
                 store_bytes: int = STORE_BYTES):
        self.store_bytes = check_count("store_bytes", store_bytes,
                                       "bytes for the kept substeps; 0 recomputes them")
        self.problem = problem
        self.phi0 = problem.check_density(phi0)
        self.objective = objective
        self.n_forward = 0
        self.n_backward = 0
        self._cache_u: np.ndarray | None = None
        self._cache_phi: np.ndarray | None = None
        self._buffers: dict[str, np.ndarray] = {}

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return self.problem.control_shape

    def check_control(self, u, name: str = "u") -> np.ndarray:
        """``u`` as a float64 array of shape (K, 2, ny, nx), or :class:`ShapeError`.

        A control of the right size and another shape (``(K, 2, nx, ny)``, or
        flattened) is refused, not reshaped: reshaping would reinterpret its
        values on other cells.
        """
        arr = np.asarray(u)
        if arr.dtype.kind not in "fiu" or arr.dtype == bool:
            raise ShapeError(
                f"{name} has dtype {arr.dtype}; a control must be a real float array of shape "
                f"(K, 2, ny, nx) = {self.shape} (convert with np.asarray({name}, dtype=float))"
            )
        if arr.shape != self.shape:
            raise ShapeError(
                f"{name} has shape {arr.shape}, expected (K, 2, ny, nx) = {self.shape}; a "
                f"control of another shape is not reshaped (its values would land on other "
                f"cells): build it as (K, 2, ny, nx), component 0 x, 1 y"
            )
        return np.asarray(arr, dtype=float)

    def _buffer(self, name: str, shape: tuple[int, ...]) -> np.ndarray:
        """The work array ``name`` of the last call if nobody else holds it, else a new one.

        First touching a fresh (K + 1) n^2 array costs up to half a forward solve;
        reusing the last one costs nothing. Another reference (a view, a caller
        that kept a returned derivative) shows in the reference count, and then
        the old array is left alone.
        """
        a = self._buffers.pop(name, None)
        # references: the local name and getrefcount's argument
        if a is None or a.shape != shape or sys.getrefcount(a) > 2:
            a = np.empty(shape)
        self._buffers[name] = a
        return a

    def _store_plan(self) -> tuple[int, int]:
        """Intervals whose substeps and whose SSP-RK2 stages fit in ``store_bytes``.

        Substeps first: keeping them saves a whole forward interval each, the
        stages only one stage per substep. With one substep per interval the
        substep state is the boundary state and is kept anyway.
        """
        p = self.problem
        K, s = p.n_intervals, p.substeps
        per = s * p.grid.nx * p.grid.ny * 8  # bytes for one interval's substeps
        budget = self.store_bytes
        m_sub = 0 if s == 1 else min(K, budget // per)
        if s > 1:
            budget -= m_sub * per
        m_stage = 0
        if p.discretization.stepper == "ssprk2" and (s == 1 or m_sub == K):
            m_stage = min(K, budget // per)
        return int(m_sub), int(m_stage)

    def state(self, u: np.ndarray, *, cache: bool = True) -> np.ndarray:
        """Densities ``phi(u)``, shape (K + 1, ny, nx).

        With ``cache`` the result is kept for the next call at the same control
        (this costs a copy of ``u``; the optimisers' combined value-and-derivative
        calls skip it).
        """
        u = self.check_control(u)
        if self._cache_u is not None and np.array_equal(u, self._cache_u):
            return self._cache_phi
        return self._forward(u, cache=cache)

    def _forward(self, u: np.ndarray, *, cache: bool, substeps=None, stages=None) -> np.ndarray:
        shape = (self.problem.n_intervals + 1,) + self.problem.grid.shape
        if cache:
            # the cached path is about to be replaced: its memory may take the new one
            # unless a caller still holds it (references: ``out`` and getrefcount's argument)
            self._cache_u = None
            out, self._cache_phi = self._cache_phi, None
            if out is None or out.shape != shape or sys.getrefcount(out) > 2:
                out = np.empty(shape)
        else:
            out = self._buffer("phi", shape)
        # the mass of each level, summed while the level is in cache, catches NaN and inf
        mass = np.empty(self.problem.n_intervals + 1)
        phi = self.problem.forward(self.phi0, u, validate=False, out=out, substeps=substeps,
                                   stages=stages, sums=mass)
        self.n_forward += 1
        if not np.all(np.isfinite(mass)):
            k = int(np.argmin(np.isfinite(mass)))
            raise NumericalError(
                f"the forward sweep produced NaN or inf by interval {k - 1} (t = "
                f"{(k - 1) * self.problem.interval:.4g} h); check the control and drift for "
                f"non-finite values and the CFL settings"
            )
        if cache:
            self._cache_u = u.copy()
            self._cache_phi = phi
        return phi

    def value(self, u: np.ndarray) -> float:
        """J(u)."""
        u = self.check_control(u)
        return float(self.objective.value(self.state(u), u, self.problem))

    def value_and_derivative(self, u: np.ndarray, *,
                             keep_state: bool = False) -> tuple[float, np.ndarray]:
        """``(J(u), dJ/du)``; the derivative has shape (K, 2, ny, nx).

        With ``keep_state`` the density path is kept as :meth:`state` keeps it, so
        that ``state(u)`` next costs no forward solve (at the price of a copy of
        ``u``): for a caller that needs the densities of the point it evaluated.
        """
        return self._value_and_derivative(u, keep_state=keep_state)

    def _value_and_derivative(self, u: np.ndarray, *, keep_state: bool,
                              initial: np.ndarray | None = None) -> tuple[float, np.ndarray]:
        u = self.check_control(u)
        p = self.problem
        m_sub, m_stage = self._store_plan()
        tail = (p.substeps,) + p.grid.shape
        sub = self._buffer("substeps", (m_sub,) + tail) if m_sub else None
        stg = self._buffer("stages", (m_stage,) + tail) if m_stage else None
        if self._cache_u is not None and np.array_equal(u, self._cache_u):
            phi = self._cache_phi
            sub = stg = None  # the cached path has no substeps: the sweep recomputes them
        else:
            phi = self._forward(u, cache=keep_state, substeps=sub, stages=stg)
        J, dphi, du_direct = self.objective.value_and_derivative(phi, u, p)
        if dphi is None:
            dphi = np.zeros(phi.shape)  # calloc: untouched pages are free
        du = self._buffer("du", self.shape)
        backward_sweep(p, phi, u, dphi, keep_costate=False, substeps=sub, stages=stg, out=du,
                       initial=initial)
        self.n_backward += 1
        if du_direct is not None:
            du += du_direct
            if not np.isfinite(du.sum()):
                raise NumericalError("the objective's derivative in u is not finite")
            if p.land is not None:
                # land controls are not variables: the transport part is zero there by
                # construction, and an objective's direct part is dropped
                du[:, :, p.land] = 0.0
        if not np.isfinite(J):
            raise NumericalError(f"the objective value is {J} at this control")
        return float(J), du

    def set_initial(self, phi0: np.ndarray) -> None:
        """Replace the initial density (checked as in the constructor); the cache is cleared."""
        self.phi0 = self.problem.check_density(phi0)
        self._cache_u = self._cache_phi = None

    def value_and_derivatives(self, u: np.ndarray, *, keep_state: bool = False
                              ) -> tuple[float, np.ndarray, np.ndarray]:
        """``(J, dJ/du, dJ/dphi0)`` at ``u`` and the functional's initial density.

        ``keep_state`` keeps the density path, as :meth:`value_and_derivative` does.

        Returns
        -------
        J : float
        du : ndarray, shape (K, 2, ny, nx)
            As :meth:`value_and_derivative` returns it (reused by the next call).
        dphi0 : ndarray, shape (ny, nx)
            The Euclidean derivative in the initial density: the discrete costate
            ``lam_0``, from the same backward sweep.

        Notes
        -----
        ``J`` depends on ``phi_0`` only through the transport, which is linear in
        it, so ``dJ/dphi_0 = E_0^T lam_1 + dJ/dphi_0|_explicit = lam_0``. The
        derivative is per cell (Euclidean); divide by ``grid.cell_area`` for the
        L2 gradient.
        """
        dphi0 = np.empty(self.problem.grid.shape)
        J, du = self._value_and_derivative(u, keep_state=keep_state, initial=dphi0)
        return J, du, dphi0

    def derivative(self, u: np.ndarray) -> np.ndarray:
        """Euclidean derivative dJ/du, shape (K, 2, ny, nx)."""
        return self.value_and_derivative(u)[1]

    def gradient(self, u: np.ndarray) -> np.ndarray:
        """L2 Riesz representative of dJ/du: the derivative / (cell_area * Dt)."""
        return self.derivative(u) / self.problem.l2_weight

    def costate(self, u: np.ndarray) -> np.ndarray:
        """Discrete costate scaled to a field, ``lam_k / cell_area``, shape (K + 1, ny, nx).

        Notes
        -----
        ``lam_k = dJ/dphi_k`` is per cell; dividing by the cell area gives the
        field that approximates the continuous costate ``lambda(x, t_k)``.
        """
        u = self.check_control(u)
        phi = self.state(u)
        _, dphi, _ = self.objective.value_and_derivative(phi, u, self.problem)
        lam, _ = backward_sweep(self.problem, phi, u, dphi)
        return lam / self.problem.grid.cell_area
