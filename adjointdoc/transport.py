"""Forward transport of an agent density: the continuity equation (6)–(10).

``d(phi)/dt + div(phi v) = 0`` on [0, Lx] x [0, Ly] with zero-flux walls, where
``v = u + w`` is the shared control plus a known drift. The control is constant
on each of K intervals of length Dt; inside an interval, a fixed number of CFL
substeps is taken, computed from the admissible speed bound ``u_max + max|w|``
and never from the current control, so the discrete problem is the same for
every optimiser iterate.

Land: an optional mask of land cells closes every face between water and land
(and between two land cells), so no flux crosses the coast and the density on
water keeps its mass; the face velocities of ``u + w`` are multiplied by the
0/1 factors of :func:`adjointdoc._kernels.faces.open_faces`.

Public pieces: :class:`Discretization` (scheme, limiter, stepper, CFL; from
:mod:`adjointdoc.discretization`),
:class:`TransportProblem` (grid, horizon, speed bound, drift, land) with
:meth:`TransportProblem.forward` and :meth:`TransportProblem.solve`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from adjointdoc._kernels import transport as kt
from adjointdoc._kernels.faces import cell_to_face, cell_to_face_adjoint, open_faces
from adjointdoc._kernels.linalg import field_sum
from adjointdoc._kernels.transport import faces_from_cells
from adjointdoc.choices import LIMITERS, SCHEMES, STEPPERS
from adjointdoc.discretization import (
    MAX_SUBSTEPS,
    PARALLEL_MIN_CELLS,
    POSITIVITY_LIMIT,
    Discretization,
)
from adjointdoc.errors import CFLError, ShapeError, ValidationError
from adjointdoc.grid import Grid

#: the kernels' "no drift" array
_NO_DRIFT = np.empty((0, 0, 0))

__all__ = [
    "SCHEMES",
    "LIMITERS",
    "STEPPERS",
    "POSITIVITY_LIMIT",
    "MAX_SUBSTEPS",
    "Discretization",
    "TransportProblem",
    "cell_to_face",
    "cell_to_face_adjoint",
    "cfl_number",
]


def cfl_number(ax: np.ndarray, ay: np.ndarray, dt: float, grid: Grid) -> float:
    """Largest outflow CFL number ``dt * max_cells(outflow rate)``.

    Notes
    -----
    The outflow rate of a cell is
    ``(max(a_{i+1/2}, 0) - min(a_{i-1/2}, 0)) / dx + (same in y) / dy``;
    donor cell keeps ``phi >= 0`` exactly when ``dt`` times it is at most 1.
    """
    ax = ax.copy()
    ay = ay.copy()
    ax[..., :, [0, -1]] = 0.0
    ay[..., [0, -1], :] = 0.0
    out_x = np.maximum(ax[..., :, 1:], 0) - np.minimum(ax[..., :, :-1], 0)
    out_y = np.maximum(ay[..., 1:, :], 0) - np.minimum(ay[..., :-1, :], 0)
    return float(dt * np.max(out_x / grid.dx + out_y / grid.dy))


@dataclass(frozen=True, eq=False)
class TransportProblem:
    """A transport problem over K control intervals.

    Parameters
    ----------
    grid : Grid
    interval : float
        Control interval Dt, hours (the paper uses 10 min = 1/6 h).
    n_intervals : int
        Number of control intervals K; the horizon is ``K * Dt``.
    speed_bound : float
        ``u_max``, km/h: every component of the control is at most this in size.
    drift : ndarray, shape (2, ny, nx) or (K, 2, ny, nx), optional
        Known drift ``w`` (an ocean current), km/h.
    discretization : Discretization
    land : ndarray of bool, shape (ny, nx), optional
        True on land cells (validated by :meth:`Grid.check_land`; stored as a
        read-only copy, None without land). Every face that touches land is
        closed: its velocity, control and drift alike, is multiplied by 0.

    Notes
    -----
    The number of substeps per interval is
    ``s = ceil(Dt S (1/dx + 1/dy) / (cfl * limit))`` with
    ``S = u_max + max|w|``; a face velocity is an average of two cell values, so
    each component is bounded by S and the outflow CFL number by
    ``(Dt/s) S (1/dx + 1/dy) <= cfl * limit``.

    With ``land`` the face velocities are ``o_f a_f`` with ``o_f = 1`` on faces
    between two water cells and 0 elsewhere (:attr:`face_factors`). A land cell
    then exchanges no flux with any neighbour, so a density that is zero on land
    stays zero there and its mass on water is conserved; the controls of land
    cells reach no open face and have no effect. The closed faces only lower the
    outflow rates, so the substep count and the CFL bound keep their form.
    """

    grid: Grid
    interval: float
    n_intervals: int
    speed_bound: float
    drift: np.ndarray | None = None
    discretization: Discretization = field(default_factory=Discretization)
    land: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not (np.isfinite(self.interval) and self.interval > 0):
            raise ValidationError(
                f"interval Dt={self.interval!r} h must be positive and finite; "
                f"the paper uses Dt = 10 min = {1 / 6:.4f} h"
            )
        if isinstance(self.n_intervals, bool) or not isinstance(self.n_intervals, int | np.integer):
            raise ValidationError(f"n_intervals={self.n_intervals!r} must be an integer >= 1")
        if self.n_intervals < 1:
            raise ValidationError(
                f"n_intervals={self.n_intervals} must be at least 1 (the horizon is K * Dt)"
            )
        if not (np.isfinite(self.speed_bound) and self.speed_bound > 0):
            raise ValidationError(
                f"speed bound u_max={self.speed_bound!r} km/h must be positive and finite "
                f"(an AUV moves at about 5.4-7.2 km/h); set u_max > 0"
            )
        if self.drift is not None:
            w = self.grid.check_drift(self.drift, self.n_intervals)
            object.__setattr__(self, "drift", w)
        object.__setattr__(self, "n_intervals", int(self.n_intervals))
        factors = None
        if self.land is not None:
            # a copy: a caller's later change of its array must not desynchronise the
            # mask from the face factors derived from it here
            land = np.array(self.grid.check_land(self.land), dtype=bool, order="C")
            land.flags.writeable = False
            object.__setattr__(self, "land", land)
            factors = open_faces(land)
            for f in factors:
                f.flags.writeable = False
        object.__setattr__(self, "_factors", factors)
        self._check_substeps()

    def _check_substeps(self) -> None:
        """Refuse a speed bound or drift whose CFL substeps exceed :data:`MAX_SUBSTEPS`."""
        g, disc = self.grid, self.discretization
        S = self.speed_bound + self.drift_bound
        need = disc.substeps_needed(self.interval, S, g.dx, g.dy)
        if need <= MAX_SUBSTEPS:
            return
        # the fastest speed (bound plus drift) that stays within the limit
        top = MAX_SUBSTEPS * disc.cfl * disc.limit / (self.interval * (1 / g.dx + 1 / g.dy))
        if self.drift_bound > self.speed_bound:
            what = (f"the drift (largest component {self.drift_bound:.4g} km/h) with the "
                    f"speed bound u_max = {self.speed_bound:.4g} km/h")
            fix = (f"a drift is in km/h (ocean currents reach a few km/h): check its unit; "
                   f"this grid and interval allow max|w| + u_max <= {top:.3g} km/h")
        else:
            what = (f"the speed bound u_max = {self.speed_bound:.4g} km/h"
                    + (f" plus the drift {self.drift_bound:.4g} km/h" if self.drift_bound
                       else ""))
            fix = (f"speeds are in km/h (an AUV moves at about 5.4-7.2 km/h): use "
                   f"speed_bound <= {top:.3g} km/h")
        raise CFLError(
            f"{what} needs {need:.3g} CFL substeps per control interval (Dt = "
            f"{self.interval:.4g} h on cells of {g.dx:.3g} x {g.dy:.3g} km), above the "
            f"limit of {MAX_SUBSTEPS:.0e} (allowed: (u_max + max|w|) Dt (1/dx + 1/dy) <= "
            f"{MAX_SUBSTEPS:.0e} x {disc.cfl * disc.limit:g}); {fix} (or coarser cells or "
            f"shorter intervals)"
        )

    # ------------------------------------------------------------- derived
    @property
    def K(self) -> int:
        return self.n_intervals

    @property
    def horizon(self) -> float:
        """T = K Dt, hours."""
        return self.n_intervals * self.interval

    @property
    def times(self) -> np.ndarray:
        """Interval boundaries ``t_k = k Dt``, shape (K + 1,), hours."""
        return np.arange(self.n_intervals + 1) * self.interval

    @property
    def drift_bound(self) -> float:
        return 0.0 if self.drift is None else float(np.max(np.abs(self.drift)))

    @property
    def substeps(self) -> int:
        """Fixed number of substeps per interval, from the speed bound."""
        g = self.grid
        S = self.speed_bound + self.drift_bound
        return max(1, math.ceil(self.discretization.substeps_needed(self.interval, S, g.dx,
                                                                    g.dy)))

    @property
    def l2_weight(self) -> float:
        """``cell_area * Dt``: the weight of one control value in the L2(A x [0, T]) product.

        A derivative divided by it is the L2 gradient; a squared Euclidean norm
        times it is the squared L2 norm (mesh-independent).
        """
        return self.grid.cell_area * self.interval

    @property
    def dt(self) -> float:
        """Substep length Dt / s, hours."""
        return self.interval / self.substeps

    @property
    def parallel(self) -> bool:
        p = self.discretization.parallel
        if p is None:
            return self.grid.nx * self.grid.ny >= PARALLEL_MIN_CELLS and numba.get_num_threads() > 1
        return bool(p)

    @property
    def control_shape(self) -> tuple[int, int, int, int]:
        return (self.n_intervals, 2) + self.grid.shape

    @property
    def face_factors(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The 0/1 factors ``(ox (ny, nx+1), oy (ny+1, nx))`` of the open faces, or None.

        None without a land mask. Read-only arrays; 1 on a face between two
        water cells, 0 on a face touching land and on the walls.
        """
        return self._factors

    @property
    def n_land(self) -> int:
        """Number of land cells (0 without a mask)."""
        return 0 if self.land is None else int(np.count_nonzero(self.land))

    def drift_at(self, k: int) -> np.ndarray | None:
        if self.drift is None:
            return None
        return self.drift if self.drift.ndim == 3 else self.drift[k]

    def velocity(self, u: np.ndarray) -> np.ndarray:
        """Transport velocity ``v = u + w``, shape (K, 2, ny, nx)."""
        if self.drift is None:
            return u
        return u + (self.drift[None] if self.drift.ndim == 3 else self.drift)

    def faces(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Face velocities of ``u + w`` per interval, (K, ny, nx+1) and (K, ny+1, nx).

        With land, multiplied by :attr:`face_factors` (zero on every closed face).
        """
        ax, ay = cell_to_face(self.velocity(u))
        if self._factors is not None:
            ax *= self._factors[0]
            ay *= self._factors[1]
        return np.ascontiguousarray(ax), np.ascontiguousarray(ay)

    def faces_at(self, u: np.ndarray, k: int, ax: np.ndarray | None = None,
                 ay: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Face velocities of ``u_k + w`` for interval k, (ny, nx+1) and (ny+1, nx).

        ``ax``/``ay`` may be given to be overwritten (reused across intervals).
        With land, multiplied by :attr:`face_factors` (zero on every closed face).
        """
        ny, nx = self.grid.shape
        ax = np.empty((ny, nx + 1)) if ax is None else ax
        ay = np.empty((ny + 1, nx)) if ay is None else ay
        w = self.drift_at(k)
        faces_from_cells(np.ascontiguousarray(u[k]), _NO_DRIFT if w is None else w, ax, ay)
        if self._factors is not None:
            ax *= self._factors[0]
            ay *= self._factors[1]
        return ax, ay

    def zero_control(self) -> np.ndarray:
        return np.zeros(self.control_shape)

    # ---------------------------------------------------------- validation
    def check_density(self, phi0: np.ndarray, name: str = "phi0", rtol: float = 1e-8) -> np.ndarray:
        """Validate an initial density: shape, finiteness, sign, unit mass, none on land."""
        phi0 = self.grid.check_field(name, phi0)
        if not np.all(np.isfinite(phi0)):
            bad = int(np.sum(~np.isfinite(phi0)))
            raise ValidationError(
                f"{name} has {bad} NaN or inf values; a density must be finite everywhere"
            )
        if np.any(phi0 < 0):
            raise ValidationError(
                f"{name} has negative values (min {phi0.min():.3g}); a density must be >= 0 "
                f"(clip with np.clip({name}, 0, None) and renormalise with grid.normalize)"
            )
        if self.land is not None and np.any(phi0[self.land] > 0):
            on_land = phi0[self.land]
            cells = int(np.count_nonzero(on_land))
            land_mass = float(np.sum(on_land)) * self.grid.cell_area
            total = float(self.grid.integrate(phi0))
            raise ValidationError(
                f"{name} has mass {land_mass:.6g} (of {total:.6g} in all) on {cells} of the "
                f"{self.n_land} land cells; sensors cannot start on land, and nothing moves "
                f"off it: zero it on land and renormalise ({name}[land] = 0, then "
                f"grid.normalize({name}))"
            )
        mass = float(self.grid.integrate(phi0))
        if abs(mass - 1.0) > rtol:
            raise ValidationError(
                f"{name} integrates to {mass:.12g}, not 1 (allowed |mass - 1| <= {rtol:g}); "
                f"normalise it with grid.normalize({name})"
            )
        return phi0

    def check_control(self, u: np.ndarray, name: str = "u") -> np.ndarray:
        """Validate a control: shape (K, 2, ny, nx), finite, within the speed bound."""
        u = np.asarray(u)
        if u.shape != self.control_shape:
            raise ShapeError(
                f"{name} has shape {u.shape}, expected (K, 2, ny, nx) = {self.control_shape}"
            )
        u = np.ascontiguousarray(u, dtype=np.float64)
        if not np.all(np.isfinite(u)):
            raise ValidationError(f"{name} contains NaN or inf; every control value must be finite")
        umax = float(np.max(np.abs(u))) if u.size else 0.0
        if umax > self.speed_bound * (1 + 1e-9):
            raise CFLError(
                f"{name} has a component of size {umax:.6g} km/h above the speed bound "
                f"u_max = {self.speed_bound:.6g} km/h, for which the {self.substeps} substeps "
                f"were sized; clip the control or raise speed_bound to at least {umax:.6g}"
            )
        return u

    def check_cfl(self, ax: np.ndarray, ay: np.ndarray) -> float:
        c = cfl_number(ax, ay, self.dt, self.grid)
        lim = self.discretization.limit
        if c > lim * (1 + 1e-12):
            need = math.ceil(self.substeps * c / lim)
            raise CFLError(
                f"CFL {c:.4g} exceeds {lim:g} for {self.discretization.scheme}; "
                f"use at least {need} substeps or dt <= {self.dt * lim / c:.4g} h"
            )
        return c

    # -------------------------------------------------------------- solves
    def forward(self, phi0: np.ndarray, u: np.ndarray | None = None, *,
                validate: bool = True, out: np.ndarray | None = None,
                substeps: np.ndarray | None = None,
                stages: np.ndarray | None = None,
                sums: np.ndarray | None = None) -> np.ndarray:
        """Densities at the interval boundaries.

        Parameters
        ----------
        phi0 : ndarray, shape (ny, nx)
            Initial density, unit mass.
        u : ndarray, shape (K, 2, ny, nx), optional
            Control per interval, km/h (zero if omitted).
        out : ndarray, shape (K + 1, ny, nx), optional
            Written with the result instead of a new array (float64, C order).
        substeps : ndarray, shape (m, s, ny, nx), optional
            Receives the density at the start of every substep of the last m
            intervals, for :func:`adjointdoc.adjoint.backward_sweep`.
        stages : ndarray, shape (m, s, ny, nx), optional
            With SSP-RK2, receives the intermediate stage of every substep of the
            last m intervals.
        sums : ndarray, shape (K + 1,), optional
            Receives the sum over the cells of every ``phi_k`` (NaN or inf if any
            entry is), taken as soon as ``phi_k`` is written, while it is in cache:
            a caller's finite-value check at no further pass over the path.

        Returns
        -------
        ndarray, shape (K + 1, ny, nx)
        """

        if u is None:
            u = self.zero_control()
        if validate:
            phi0 = self.check_density(phi0)
            u = self.check_control(u)
        g = self.grid
        K, s = self.n_intervals, self.substeps
        sch, lim, stp = self.discretization.codes()
        shape = (K + 1,) + g.shape
        if out is None:
            phi = np.empty(shape)
        else:
            if out.shape != shape or out.dtype != np.float64 or not out.flags.c_contiguous:
                raise ShapeError(f"out must be a C-contiguous float64 array of shape {shape}, "
                                 f"got {out.dtype} {out.shape}")
            phi = out
        first_sub = self._stored_from(substeps, "substeps")
        first_stage = self._stored_from(stages, "stages")
        if sums is not None and sums.shape != (K + 1,):
            raise ShapeError(f"sums must have shape (K + 1,) = {(K + 1,)}, got {sums.shape}")
        phi[0] = phi0
        if sums is not None:
            sums[0] = field_sum(phi[0])
        empty = np.empty((0,) + g.shape)
        cx, cy = self.dt / g.dx, self.dt / g.dy
        run = kt.advance_threaded if self.parallel else kt.advance
        ax, ay = np.empty((g.ny, g.nx + 1)), np.empty((g.ny + 1, g.nx))
        for k in range(K):
            # face velocities one interval at a time: O(grid) memory, not O(K grid)
            self.faces_at(u, k, ax, ay)
            if validate:
                self.check_cfl(ax, ay)
            store = substeps[k - first_sub] if k >= first_sub else empty
            stg = stages[k - first_stage] if k >= first_stage else empty
            run(phi[k], ax, ay, cx, cy, s, sch, lim, stp, phi[k + 1], store, stg)
            if sums is not None:
                sums[k + 1] = field_sum(phi[k + 1])
        return phi

    def _stored_from(self, store: np.ndarray | None, name: str) -> int:
        """First interval whose substeps ``store`` (m, s, ny, nx) holds: K - m (K if None)."""
        if store is None:
            return self.n_intervals
        m = store.shape[0]
        want = (m, self.substeps) + self.grid.shape
        if store.shape != want or m > self.n_intervals or store.dtype != np.float64 \
                or not store.flags.c_contiguous:
            raise ShapeError(f"{name} must be a C-contiguous float64 array of shape (m, s, ny, nx)"
                             f" = {want} with m <= K = {self.n_intervals}, got {store.shape}")
        return self.n_intervals - m

    def describe(self) -> dict:
        """Plain-data description for dataset attributes.

        With a land mask it also holds ``land_cells``, the number of land cells.
        """
        out = {
            "grid": self.grid.to_dict(),
            "interval_hours": self.interval,
            "n_intervals": self.n_intervals,
            "speed_bound_kmh": self.speed_bound,
            "drift_bound_kmh": self.drift_bound,
            "substeps": self.substeps,
            **self.discretization.to_dict(),
        }
        if self.land is not None:
            out["land_cells"] = self.n_land
        return out
