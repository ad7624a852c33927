"""Grid transfers of coarse-to-fine continuation: prolongation and restriction."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from adjointdoc.controls import prolong, restrict
from adjointdoc.errors import ValidationError
from adjointdoc.grid import Grid


def _centres(g: Grid) -> tuple[np.ndarray, np.ndarray]:
    return (np.arange(g.ny) + 0.5) * g.dy, (np.arange(g.nx) + 0.5) * g.dx


@pytest.mark.parametrize("shape", [((6, 5), (12, 10)), ((8, 8), (16, 16)), ((7, 9), (20, 11))])
def test_prolong_is_bilinear_interpolation_between_centres(shape):
    """Equal to scipy's linear interpolation on the cell centres, held constant beyond them."""
    (nyc, nxc), (nyf, nxf) = shape
    coarse, fine = Grid(nxc, nyc, 30.0, 27.0), Grid(nxf, nyf, 30.0, 27.0)
    rng = np.random.default_rng(5)
    field = rng.standard_normal((3, 2, nyc, nxc))
    yc, xc = _centres(coarse)
    yf, xf = _centres(fine)
    pts = np.stack(np.meshgrid(np.clip(yf, yc[0], yc[-1]), np.clip(xf, xc[0], xc[-1]),
                               indexing="ij"), axis=-1)
    got = prolong(field, coarse, fine)
    assert got.shape == (3, 2, nyf, nxf) and got.dtype == np.float64
    for idx in np.ndindex(3, 2):
        ref = RegularGridInterpolator((yc, xc), field[idx])(pts)
        np.testing.assert_allclose(got[idx], ref, rtol=0, atol=1e-13)


def test_prolong_keeps_constants_and_linear_fields_and_takes_float32():
    coarse, fine = Grid(8, 6, 16.0, 12.0), Grid(16, 12, 16.0, 12.0)
    yc, xc = _centres(coarse)
    yf, xf = _centres(fine)
    lin = 2.0 * xc[None, :] - 0.5 * yc[:, None] + 1.0
    got = prolong(lin, coarse, fine)
    inside = (slice(1, -1), slice(1, -1))  # the centres strictly between coarse centres
    np.testing.assert_allclose(got[inside], (2.0 * xf[None, :] - 0.5 * yf[:, None] + 1.0)[inside],
                               atol=1e-12)
    np.testing.assert_array_equal(prolong(np.full((6, 8), 3.25), coarse, fine), 3.25)
    f32 = np.random.default_rng(1).standard_normal((4, 6, 8)).astype(np.float32)
    np.testing.assert_array_equal(prolong(f32, coarse, fine),
                                  prolong(f32.astype(np.float64), coarse, fine))
    ints = np.arange(48).reshape(6, 8)
    np.testing.assert_array_equal(prolong(ints, coarse, fine), prolong(ints * 1.0, coarse, fine))


def test_restrict_averages_and_undoes_prolong_of_constants():
    coarse, fine = Grid(4, 3, 8.0, 6.0), Grid(8, 6, 8.0, 6.0)
    f = np.random.default_rng(2).standard_normal((2, 6, 8))
    r = restrict(f, fine, coarse)
    np.testing.assert_allclose(r.sum(axis=(-2, -1)) * 4, f.sum(axis=(-2, -1)), rtol=1e-13)
    np.testing.assert_allclose(r[0, 1, 2], f[0, 2:4, 4:6].mean(), rtol=1e-14)
    c = np.full((3, 4), 1.5)
    np.testing.assert_allclose(restrict(prolong(c, coarse, fine), fine, coarse), c)


def test_transfer_errors():
    coarse, fine = Grid(4, 3, 8.0, 6.0), Grid(8, 6, 8.0, 6.0)
    with pytest.raises(ValidationError, match="different regions"):
        prolong(np.zeros((3, 4)), coarse, Grid(8, 6, 9.0, 6.0))
    with pytest.raises(ValidationError, match="last two axes"):
        prolong(np.zeros((4, 3)), coarse, fine)
    with pytest.raises(ValidationError, match="different regions"):
        restrict(np.zeros((6, 8)), fine, Grid(3, 3, 9.0, 6.0))
    with pytest.raises(ValidationError, match="last two axes"):
        restrict(np.zeros((8, 6)), fine, coarse)


def test_restrict_of_any_ratio_is_the_exact_cell_average():
    # 7 x 5 cells to 3 x 2 (the continuation's odd grids): each coarse cell's mean is
    # the integral over it of the piecewise-constant fine field, computed here on a
    # common refinement (lcm cells) that both grids' edges fall on
    fine, coarse = Grid(7, 5, 7.0, 5.0), Grid(3, 2, 7.0, 5.0)
    f = np.random.default_rng(3).random((5, 7))
    common = np.repeat(np.repeat(f, 2, axis=0), 3, axis=1)  # 10 x 21 sub-cells
    want = common.reshape(2, 5, 3, 7).mean(axis=(1, 3))
    r = restrict(f, fine, coarse)
    np.testing.assert_allclose(r, want, rtol=1e-14)
    assert abs(coarse.integrate(r) - fine.integrate(f)) <= 1e-14 * fine.integrate(f)
    assert r.min() >= 0
