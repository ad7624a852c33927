"""Uniform cell-centred grid over the rectangle [0, Lx] x [0, Ly].

Arrays on the grid are shaped ``(ny, nx)`` with x varying fastest. Lengths are
in kilometres and times in hours throughout adjointdoc.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import xarray as xr
from scipy.special import erf

from adjointdoc.errors import ShapeError, ValidationError

__all__ = ["Grid"]


@dataclass(frozen=True)
class Grid:
    """Uniform cell-centred grid.

    Parameters
    ----------
    nx, ny : int
        Number of cells in x and y, each at least 2.
    Lx, Ly : float
        Extent of the region in km, positive and finite.

    Notes
    -----
    Cell ``(j, i)`` covers ``[i dx, (i+1) dx] x [j dy, (j+1) dy]`` with centre
    ``((i + 1/2) dx, (j + 1/2) dy)``. The x faces are shaped ``(ny, nx + 1)``
    and the y faces ``(ny + 1, nx)``; faces 0 and n are the walls.
    """

    nx: int
    ny: int
    Lx: float
    Ly: float
    dx: float = field(init=False)
    dy: float = field(init=False)

    def __post_init__(self) -> None:
        for name in ("nx", "ny"):
            n = getattr(self, name)
            if isinstance(n, bool) or not isinstance(n, int | np.integer):
                raise ValidationError(
                    f"grid {name}={n!r} must be an integer >= 2; pass e.g. {name}=64"
                )
            if n < 2:
                raise ValidationError(
                    f"grid {name}={n} is too small: a grid needs at least 2 cells per "
                    f"direction (allowed: {name} >= 2); use e.g. {name}=64"
                )
        for name in ("Lx", "Ly"):
            L = getattr(self, name)
            if not np.isfinite(L) or L <= 0:
                raise ValidationError(
                    f"grid {name}={L!r} km must be positive and finite (allowed: 0 < {name} < inf)"
                )
        object.__setattr__(self, "nx", int(self.nx))
        object.__setattr__(self, "ny", int(self.ny))
        object.__setattr__(self, "Lx", float(self.Lx))
        object.__setattr__(self, "Ly", float(self.Ly))
        object.__setattr__(self, "dx", self.Lx / self.nx)
        object.__setattr__(self, "dy", self.Ly / self.ny)

    # ------------------------------------------------------------------ geometry
    @property
    def shape(self) -> tuple[int, int]:
        """Array shape ``(ny, nx)``."""
        return (self.ny, self.nx)

    @property
    def cell_area(self) -> float:
        """Area of one cell, km^2."""
        return self.dx * self.dy

    @property
    def area(self) -> float:
        """Area of the region, km^2."""
        return self.Lx * self.Ly

    @property
    def x(self) -> np.ndarray:
        """Cell-centre x coordinates, shape (nx,), km."""
        return (np.arange(self.nx) + 0.5) * self.dx

    @property
    def y(self) -> np.ndarray:
        """Cell-centre y coordinates, shape (ny,), km."""
        return (np.arange(self.ny) + 0.5) * self.dy

    @property
    def x_edges(self) -> np.ndarray:
        """Face x coordinates, shape (nx + 1,), km."""
        return np.arange(self.nx + 1) * self.dx

    @property
    def y_edges(self) -> np.ndarray:
        """Face y coordinates, shape (ny + 1,), km."""
        return np.arange(self.ny + 1) * self.dy

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centre coordinates ``(X, Y)``, each shape (ny, nx)."""
        return np.meshgrid(self.x, self.y)

    @property
    def centre(self) -> tuple[float, float]:
        """Centre of the region ``(Lx / 2, Ly / 2)``, km."""
        return (0.5 * self.Lx, 0.5 * self.Ly)

    # ---------------------------------------------------------------- densities
    def integrate(self, f: np.ndarray) -> np.ndarray | float:
        """Midpoint-rule integral over the region of the trailing two axes.

        Parameters
        ----------
        f : ndarray, shape (..., ny, nx)

        Returns
        -------
        float or ndarray, shape (...)
        """
        return np.sum(f, axis=(-2, -1)) * self.cell_area

    def normalize(self, phi: np.ndarray) -> np.ndarray:
        """Scale ``phi`` so that its integral is one."""
        mass = self.integrate(phi)
        if not np.all(np.asarray(mass) > 0):
            raise ValidationError("cannot normalise a density with zero or negative mass")
        return phi / np.asarray(mass)[..., None, None]

    def gaussian(self, mean: tuple[float, float], cov) -> np.ndarray:
        """Cell averages of a Gaussian PDF, renormalised to unit mass on the grid.

        Parameters
        ----------
        mean : (2,) km
        cov : float or (2, 2) km^2
            A scalar is an isotropic variance.

        Returns
        -------
        ndarray, shape (ny, nx)

        Notes
        -----
        Cell averages are exact for a Gaussian with diagonal covariance (products
        of error-function differences), which avoids a midpoint-rule error of
        O(dx^2) in convergence tests. A full covariance falls back to the
        midpoint value.
        """
        cov = np.asarray(cov, dtype=float)
        if cov.ndim == 0:
            cov = np.eye(2) * cov
        if cov.shape != (2, 2) or not np.all(np.linalg.eigvalsh(cov) > 0):
            raise ValidationError(f"covariance {cov.tolist()} must be a positive-definite 2x2")
        m = np.asarray(mean, dtype=float)
        if m.shape != (2,) or not np.all(np.isfinite(m)):
            raise ValidationError(f"mean {np.asarray(mean).tolist()} must be two finite "
                                  f"coordinates (x, y) in km")
        mx, my = m
        if abs(cov[0, 1]) == 0.0:
            sx, sy = np.sqrt(cov[0, 0]), np.sqrt(cov[1, 1])
            cx = 0.5 * np.diff(erf((self.x_edges - mx) / (np.sqrt(2) * sx)))
            cy = 0.5 * np.diff(erf((self.y_edges - my) / (np.sqrt(2) * sy)))
            phi = np.outer(cy, cx) / self.cell_area
        else:
            X, Y = self.mesh()
            d = np.stack([X - mx, Y - my], axis=-1)
            icov = np.linalg.inv(cov)
            q = np.einsum("...i,ij,...j->...", d, icov, d)
            phi = np.exp(-0.5 * q)
        if not self.integrate(phi) > 1e-300:
            # the truncated Gaussian is renormalised on the region: it needs some mass there
            out = float(np.hypot(max(0.0, -mx, mx - self.Lx), max(0.0, -my, my - self.Ly)))
            sd = float(np.sqrt(np.max(np.linalg.eigvalsh(cov))))
            raise ValidationError(
                f"the Gaussian with mean ({mx:g}, {my:g}) km and covariance {cov.tolist()} "
                f"km^2 has no mass on the region [0, {self.Lx:g}] x [0, {self.Ly:g}] km: its "
                f"mean lies {out:.4g} km ({out / sd:.3g} standard deviations) outside; move "
                f"the mean inside the region or widen the covariance"
            )
        return self.normalize(phi)

    def uniform(self) -> np.ndarray:
        """The uniform density 1 / area, shape (ny, nx)."""
        return np.full(self.shape, 1.0 / self.area)

    def check_field(self, name: str, a: np.ndarray, lead: tuple[int, ...] = ()) -> np.ndarray:
        """Return ``a`` as a float64 array shaped ``lead + (ny, nx)`` or raise.

        Raises
        ------
        ShapeError
            If the shape or dtype does not fit, with the expected shape in the message.
        """
        want = tuple(lead) + self.shape
        arr = np.asarray(a)
        if arr.dtype.kind not in "fiu" or arr.dtype == bool:
            raise ShapeError(
                f"{name} has dtype {arr.dtype}; it must be a real float array "
                f"of shape {want} (convert with np.asarray({name}, dtype=float))"
            )
        if arr.shape != want:
            raise ShapeError(
                f"{name} has shape {arr.shape}, expected {want} "
                f"(arrays on the grid are (..., ny, nx) = (..., {self.ny}, {self.nx}))"
            )
        return np.ascontiguousarray(arr, dtype=np.float64)

    def check_land(self, land, name: str = "land") -> np.ndarray:
        """Return a land mask as a C-contiguous bool array of shape (ny, nx) or raise.

        Parameters
        ----------
        land : array_like of bool, shape (ny, nx)
            True on land cells. Numbers 0 and 1 are accepted.

        Raises
        ------
        ShapeError
            On another shape or a non-boolean dtype.
        ValidationError
            If every cell is land (there is no water for sensors or targets).
        """
        arr = np.asarray(land)
        if arr.shape != self.shape:
            raise ShapeError(f"{name} has shape {arr.shape}, expected (ny, nx) = {self.shape}")
        if arr.dtype != bool:
            if arr.dtype.kind not in "iuf" or not np.all((arr == 0) | (arr == 1)):
                raise ShapeError(f"{name} must be a boolean mask (True on land) or 0/1 "
                                 f"numbers; got dtype {arr.dtype}")
            arr = arr != 0
        if arr.all():
            raise ValidationError(f"{name} covers every cell of the grid: at least one cell "
                                  "must be water; check the region or the mask file")
        return np.ascontiguousarray(arr)

    def check_drift(self, w, n_intervals: int, *, control_times: bool = False) -> np.ndarray:
        """Return a known drift (an ocean current, km/h) as float64 or raise.

        The one rule for a drift field, for the density (``TransportProblem``)
        and for the agents (``simulate_agents``).

        Parameters
        ----------
        w : array_like, shape (2, ny, nx) or (K, 2, ny, nx)
            Static, or one field per control interval.
        n_intervals : int
            K, the number of control intervals.
        control_times : bool
            Also accept ``(K + 1, 2, ny, nx)`` (a field at every control time);
            the last field is dropped, since interval k uses the field at t_k.

        Returns
        -------
        ndarray, shape (2, ny, nx) or (K, 2, ny, nx)

        Raises
        ------
        ShapeError
            On another shape or a non-real dtype, with the allowed shapes.
        ValidationError
            On a NaN or inf value.
        """
        K = int(n_intervals)
        arr = np.asarray(w)
        shapes = [(2,) + self.shape, (K, 2) + self.shape]
        if control_times:
            shapes.append((K + 1, 2) + self.shape)
        if arr.shape not in shapes:
            allowed = " or ".join(f"{n} = {s}" for n, s in zip(
                ("(2, ny, nx)", "(K, 2, ny, nx)", "(K + 1, 2, ny, nx)"), shapes, strict=False))
            raise ShapeError(f"drift has shape {arr.shape}; expected {allowed}")
        arr = self.check_field("drift", arr, lead=arr.shape[:-2])
        if arr.ndim == 4 and arr.shape[0] == K + 1:
            arr = np.ascontiguousarray(arr[:K])
        if not np.all(np.isfinite(arr)):
            bad = int(np.count_nonzero(~np.isfinite(arr)))
            raise ValidationError(f"drift contains NaN or inf ({bad} of {arr.size} values); "
                                  "every value must be finite")
        return arr

    # ------------------------------------------------------------------- xarray
    def coords(self) -> dict:
        """xarray coordinates ``x`` and ``y`` (cell centres, km) with attributes."""
        return {
            "x": xr.Variable("x", self.x, {"units": "km", "long_name": "easting (cell centre)"}),
            "y": xr.Variable("y", self.y, {"units": "km", "long_name": "northing (cell centre)"}),
        }

    def to_dict(self) -> dict:
        """Plain-data description, for dataset attributes and TOML."""
        return {"nx": self.nx, "ny": self.ny, "Lx": self.Lx, "Ly": self.Ly}
