"""Objective terms of the reduced functional.

An objective term maps the discrete path ``(phi, u)`` to a number and supplies
its Euclidean derivatives with respect to every entry of ``phi`` and ``u``.
Terms compose with ``+`` and scalar ``*``.

Conventions (shared by every term)
----------------------------------
``phi`` : ndarray, shape (K + 1, ny, nx)
    Density at the interval boundaries ``t_k = k Dt``, k = 0..K.
``u`` : ndarray, shape (K, 2, ny, nx)
    Cell-centred control, constant on interval k = [t_k, t_{k+1}); component
    0 is x, component 1 is y (km/h).
``problem`` : object with ``grid`` (:class:`adjointdoc.grid.Grid`),
    ``interval`` (Dt, hours), ``n_intervals`` (K) and ``times`` (K + 1,).

Running terms use the left-endpoint rule in time, ``Dt sum_{k<K} l(phi_k, u_k)``,
which matches the piecewise-constant control: the density that enters interval k
is the one the control of interval k acts on.

``derivative`` returns ``(dJ/dphi, dJ/du)``: arrays of the same shapes as
``phi`` and ``u`` holding the partial derivatives of the *discrete* J with respect
to each entry (no division by cell area or Dt). Either may be ``None`` for zero.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from adjointdoc._kernels import effort as ke
from adjointdoc._kernels.faces import cell_to_face, cell_to_face_adjoint
from adjointdoc.errors import ShapeError, ValidationError

__all__ = [
    "Objective",
    "WeightedSum",
    "TrackingTerm",
    "TerminalTrackingTerm",
    "ControlEffort",
    "TerminalPotential",
]


class Objective(ABC):
    """A differentiable functional of the discrete path."""

    #: short machine name, used in dataset attributes and tables
    name: str = "objective"

    @abstractmethod
    def value(self, phi: np.ndarray, u: np.ndarray, problem) -> float:
        """J(phi, u)."""

    @abstractmethod
    def derivative(self, phi: np.ndarray, u: np.ndarray, problem):
        """Partial derivatives ``(dJ/dphi, dJ/du)``; shapes of ``phi`` and ``u``, or None."""

    def value_and_derivative(self, phi, u, problem):
        """``(J, dJ/dphi, dJ/du)``; override when sharing work pays."""
        return (self.value(phi, u, problem), *self.derivative(phi, u, problem))

    # ----------------------------------------------------------- composition
    def __add__(self, other: Objective) -> WeightedSum:
        return WeightedSum([(1.0, self), (1.0, other)])

    def __rmul__(self, w: float) -> WeightedSum:
        return WeightedSum([(float(w), self)])

    __mul__ = __rmul__

    def describe(self) -> dict:
        """Plain-data description for dataset attributes."""
        return {"name": self.name}


class WeightedSum(Objective):
    """``sum_i w_i J_i``; flattens nested sums."""

    name = "sum"

    def __init__(self, terms):
        flat = []
        for w, t in terms:
            if not np.isfinite(w):
                raise ValidationError(f"objective weight {w!r} must be finite")
            if isinstance(t, WeightedSum):
                flat.extend((w * wi, ti) for wi, ti in t.terms)
            else:
                flat.append((float(w), t))
        self.terms = flat

    def value(self, phi, u, problem):
        return float(sum(w * t.value(phi, u, problem) for w, t in self.terms))

    def derivative(self, phi, u, problem):
        return self.value_and_derivative(phi, u, problem)[1:]

    def value_and_derivative(self, phi, u, problem):
        J = 0.0
        dphi = du = None
        own_phi = own_u = False  # whether dphi/du are ours to add into
        for w, t in self.terms:
            j, gp, gu = t.value_and_derivative(phi, u, problem)
            J += w * j
            dphi, own_phi = _accumulate(dphi, own_phi, w, gp)
            du, own_u = _accumulate(du, own_u, w, gu)
            del gp, gu  # free a term's derivatives before the next term makes its own
        return (J, np.zeros(phi.shape) if dphi is None else dphi,
                np.zeros(u.shape) if du is None else du)

    def describe(self):
        return {"name": "sum", "terms": [{"weight": w, **t.describe()} for w, t in self.terms]}


def _target(target, allowed: tuple[str, ...], name: str = "target",
            what: str = "a reference density") -> np.ndarray:
    """A field (e.g. a reference density) as a finite float array with ``allowed`` dims."""
    arr = np.asarray(target)
    if arr.dtype.kind not in "fiu" or arr.dtype == bool:
        raise ShapeError(
            f"{name} has dtype {arr.dtype}; it must be a real float array of shape "
            f"{' or '.join(allowed)} (convert with np.asarray({name.split()[-1]}, dtype=float))"
        )
    if arr.ndim not in {a.count(",") + 1 for a in allowed}:
        raise ShapeError(f"{name} has shape {arr.shape}; expected {' or '.join(allowed)}")
    arr = arr.astype(float)
    if not np.all(np.isfinite(arr)):
        bad = int(np.sum(~np.isfinite(arr)))
        raise ValidationError(
            f"{name} has {bad} NaN or inf values; {what} must be finite "
            f"everywhere (J would be NaN)"
        )
    return arr


def _target_on(target: np.ndarray, problem, per_interval: bool,
               name: str = "target") -> np.ndarray:
    """``target``, checked against the problem's grid (and K, if ``per_interval``)."""
    g = problem.grid
    ok = [g.shape] + ([(problem.n_intervals, *g.shape)] if per_interval else [])
    if target.shape not in ok:
        want = f"(ny, nx) = {g.shape}"
        if per_interval:
            want += f" or (K, ny, nx) = {(problem.n_intervals, *g.shape)}"
        raise ShapeError(f"{name} has shape {target.shape}, expected {want}")
    return target


def _accumulate(acc, own, w, g):
    """``acc + w g`` with as few path-sized arrays as possible: ``(sum, owned)``.

    A term's own derivative is used as it is when its weight is 1 and it is
    the first (it is never written into: ``owned`` stays false until a second
    term makes a new sum); ``w g`` is added one level at a time, so that no
    path-sized temporary appears at the peak of the memory.
    """
    if g is None:
        return acc, own
    if acc is None:
        return (g, False) if w == 1.0 else (w * g, True)
    if not own:
        acc = acc.copy()
    for k in range(g.shape[0]):
        acc[k] += w * g[k]
    return acc, True


class TrackingTerm(Objective):
    """Running quadratic tracking ``(1/2) int_0^T int (phi - phi_ref)^2 dx dt``.

    Parameters
    ----------
    target : ndarray, shape (ny, nx) or (K, ny, nx)
        Reference density, static or one per interval.

    Notes
    -----
    Discretely ``J = Dt dA / 2 sum_{k=0}^{K-1} sum_cells (phi_k - r_k)^2``.
    """

    name = "tracking"

    def __init__(self, target: np.ndarray):
        self.target = _target(target, ("(ny, nx)", "(K, ny, nx)"))

    def _diff(self, phi, problem):
        K = phi.shape[0] - 1
        r = _target_on(self.target, problem, per_interval=True)
        return phi[:K] - (r if r.ndim == 3 else r[None])

    def value(self, phi, u, problem):
        d = self._diff(phi, problem)
        return 0.5 * problem.interval * problem.grid.cell_area * float(np.sum(d * d))

    def derivative(self, phi, u, problem):
        g = np.zeros_like(phi)
        g[:-1] = problem.interval * problem.grid.cell_area * self._diff(phi, problem)
        return g, None


class TerminalTrackingTerm(Objective):
    """Terminal quadratic tracking ``(1/2) int (phi_T - phi_ref)^2 dx``."""

    name = "terminal_tracking"

    def __init__(self, target: np.ndarray):
        self.target = _target(target, ("(ny, nx)",))

    def value(self, phi, u, problem):
        d = phi[-1] - _target_on(self.target, problem, per_interval=False)
        return 0.5 * problem.grid.cell_area * float(np.sum(d * d))

    def derivative(self, phi, u, problem):
        g = np.zeros_like(phi)
        g[-1] = problem.grid.cell_area * (phi[-1] - _target_on(self.target, problem, False))
        return g, None


class ControlEffort(Objective):
    """Control effort ``(eps/2) int_0^T int phi |u|^2 dx dt``, the agents' kinetic energy.

    Notes
    -----
    The energy is charged on the faces, where the transport sees the control,
    with the density the flux carries there: with the control's face velocities
    ``a = cell_to_face(u_k)`` and the scheme's upwind face state ``phi_f`` (the
    donor cell value, or the limited MUSCL reconstruction; upwind with respect
    to the transport velocity ``u + w``),

        J = eps Dt dA / 2 sum_k [ sum_{x faces} phi_f a_x^2 + sum_{y faces} phi_f a_y^2 ].

    Without drift this is ``sum F a``, the mass flux times the velocity: the
    kinetic energy of the mass that actually crosses each face. Charging
    ``phi_cell |u_cell|^2`` instead lets an optimiser move mass for free: a fast
    control on the empty cell ahead of a front and none on the occupied cell give
    a non-zero face velocity at no cost.

    The density of interval k is ``phi_k`` at its start, which is exact for one
    substep per interval and first-order in Dt otherwise; choose Dt so that
    ``problem.substeps == 1`` where the effort term decides the answer.

    The value and both derivatives come from the Numba kernels of
    :mod:`adjointdoc._kernels.effort`, one interval at a time (threaded over the
    intervals when ``problem.parallel``); their NumPy twin is
    ``adjointdoc._kernels.reference.control_effort``.

    With land (``problem.face_factors``), the face velocities of the control and
    of the transport are those the transport sees, ``o a`` with ``o = 0`` on every
    face touching land: a closed face carries no mass and is not charged, and
    the derivative in the control of a land cell is zero. Without a land cell
    every factor of an interior face is 1 and the kernels above are used.
    """

    name = "control_effort"

    def __init__(self, eps: float = 1.0):
        if not (np.isfinite(eps) and eps >= 0):
            raise ValidationError(f"control effort weight eps={eps!r} must be >= 0 and finite")
        self.eps = float(eps)

    def value(self, phi, u, problem):
        return self.value_and_derivative(phi, u, problem)[0]

    def derivative(self, phi, u, problem):
        return self.value_and_derivative(phi, u, problem)[1:]

    def value_and_derivative(self, phi, u, problem):
        c = 0.5 * self.eps * problem.interval * problem.grid.cell_area
        sch, lim, _ = problem.discretization.codes()
        K = problem.n_intervals
        u = np.ascontiguousarray(u, dtype=np.float64)
        phi = np.ascontiguousarray(phi, dtype=np.float64)
        factors = getattr(problem, "face_factors", None)
        if factors is not None and problem.n_land > 0:
            return self._on_open_faces(phi, u, problem, c, factors)
        w = problem.drift
        w = np.empty((0,) + u.shape[1:]) if w is None else (w[None] if w.ndim == 3 else w)
        gphi = np.empty_like(phi)
        gphi[K:] = 0.0  # the density at the end of the horizon is not charged
        du = np.empty_like(u)
        energy = np.empty(K)
        run = ke.effort_path_parallel if problem.parallel else ke.effort_path
        run(phi, u, w, sch, lim, problem.discretization.frozen_limiter, c, gphi, du, energy)
        return float(energy.sum()), gphi, du

    @staticmethod
    def _on_open_faces(phi, u, problem, c, factors):
        """The effort charged on the open faces only: ``(J, dJ/dphi, dJ/du)``.

        ``J = c sum_k sum_faces S_k (o a_k)^2`` with ``a_k = A(u_k)``, the face
        states ``S_k`` upwind of the transport's face velocities ``o A(u_k + w)``;
        ``dJ/du_k = A^T (o 2 c S_k o a_k)`` and ``dJ/dphi_k = S_k'^T (c (o a_k)^2)``.
        """

        ox, oy = factors
        sch, lim, _ = problem.discretization.codes()
        frozen = problem.discretization.frozen_limiter
        K = problem.n_intervals
        ux, uy = cell_to_face(u)
        ux *= ox
        uy *= oy
        vx, vy = problem.faces(u)  # the transport's (closed faces zero), for the upwind side
        gphi = np.empty_like(phi)
        gphi[K:] = 0.0  # the density at the end of the horizon is not charged
        sx, sy = np.empty(ox.shape), np.empty(oy.shape)
        gx, gy = np.empty(ux.shape), np.empty(uy.shape)
        energy = np.empty(K)
        for k in range(K):
            ke.face_states(phi[k], vx[k], vy[k], sch, lim, sx, sy)
            ax2, ay2 = ux[k] * ux[k], uy[k] * uy[k]
            energy[k] = float(np.sum(sx * ax2) + np.sum(sy * ay2))
            ke.face_states_adjoint(phi[k], vx[k], vy[k], c * ax2, c * ay2, sch, lim, frozen,
                                   gphi[k])
            gx[k] = (2.0 * c) * sx * ux[k] * ox
            gy[k] = (2.0 * c) * sy * uy[k] * oy
        return c * float(energy.sum()), gphi, cell_to_face_adjoint(gx, gy)

    def describe(self):
        return {"name": self.name, "eps": self.eps}


class TerminalPotential(Objective):
    """Terminal cost ``int phi_T g(x) dx``.

    Parameters
    ----------
    g : ndarray, shape (ny, nx)
        Potential at the cell centres.
    """

    name = "terminal_potential"

    def __init__(self, g: np.ndarray):
        self.g = _target(g, ("(ny, nx)",), "TerminalPotential g", "a potential")

    def value(self, phi, u, problem):
        g = _target_on(self.g, problem, False, "TerminalPotential g")
        return problem.grid.cell_area * float(np.sum(phi[-1] * g))

    def derivative(self, phi, u, problem):
        g = _target_on(self.g, problem, False, "TerminalPotential g")
        # np.zeros, not zeros_like: the untouched pages of a large calloc'd array cost
        # nothing to make (zeros_like writes all K + 1 levels: a third of a forward solve)
        gphi = np.zeros(phi.shape)
        gphi[-1] = problem.grid.cell_area * g
        return gphi, None
