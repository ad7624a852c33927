"""Control-effort kernels: face states and their transpose against the NumPy twins."""

from __future__ import annotations

import numpy as np
import pytest

from adjointdoc._kernels import effort as ke
from adjointdoc._kernels import reference as R
from adjointdoc._kernels import transport as kt
from adjointdoc.grid import Grid
from adjointdoc.objectives import ControlEffort
from adjointdoc.transport import Discretization, TransportProblem

SCHEMES = [(kt.DONOR, kt.MINMOD, False), (kt.MUSCL, kt.MINMOD, False),
           (kt.MUSCL, kt.VANLEER, False), (kt.MUSCL, kt.VANLEER, True)]
SCHEME_IDS = ["donor", "muscl-minmod", "muscl-vanleer", "muscl-vanleer-frozen"]
SHAPES = [(1, 1), (1, 4), (3, 1), (2, 2), (9, 13), (20, 17)]


def _rel(a, b):
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


@pytest.mark.parametrize("shape", SHAPES, ids=[f"{a}x{b}" for a, b in SHAPES])
@pytest.mark.parametrize(("scheme", "limiter", "frozen"), SCHEMES, ids=SCHEME_IDS)
def test_face_states_and_transpose_match_numpy_twin(rng, shape, scheme, limiter, frozen):
    ny, nx = shape
    phi = rng.random(shape)
    ax, ay = rng.standard_normal((ny, nx + 1)), rng.standard_normal((ny + 1, nx))
    sx, sy = np.full(ax.shape, np.nan), np.full(ay.shape, np.nan)
    ke.face_states(phi, ax, ay, scheme, limiter, sx, sy)
    rx, ry = R.upwind_states(phi, ax, ay, scheme, limiter)
    if rx.size:
        assert _rel(sx[:, 1:-1], rx) <= 1e-14
    if ry.size:
        assert _rel(sy[1:-1], ry) <= 1e-14
    assert np.all(sx[:, [0, -1]] == 0) and np.all(sy[[0, -1]] == 0)  # walls carry nothing
    bx, by = rng.standard_normal(ax.shape), rng.standard_normal(ay.shape)
    pb = np.full(shape, np.nan)
    ke.face_states_adjoint(phi, ax, ay, bx, by, scheme, limiter, frozen, pb)
    ref = R.upwind_states_adjoint(phi, ax, ay, bx[:, 1:-1], by[1:-1], scheme, limiter, frozen)
    assert _rel(pb, ref) <= 1e-14 or np.all(ref == 0) and np.all(pb == 0)


@pytest.mark.parametrize(("scheme", "limiter", "frozen"), SCHEMES[:3], ids=SCHEME_IDS[:3])
def test_face_state_tangent_twin_matches_finite_differences(rng, scheme, limiter, frozen):
    phi = rng.random((11, 13)) + 0.5
    ax, ay = rng.standard_normal((11, 14)), rng.standard_normal((12, 13))
    d = rng.standard_normal(phi.shape)
    tx, ty = R.upwind_states_tlm(phi, ax, ay, d, scheme, limiter, frozen)
    errs = []
    for h in (1e-3, 1e-4):
        px, py = R.upwind_states(phi + h * d, ax, ay, scheme, limiter)
        mx, my = R.upwind_states(phi - h * d, ax, ay, scheme, limiter)
        errs.append(max(np.max(np.abs((px - mx) / (2 * h) - tx)),
                        np.max(np.abs((py - my) / (2 * h) - ty))))
    # central differences: the error falls like h^2 (or is round-off for the linear schemes)
    assert errs[1] < max(1e-9, 0.05 * errs[0])


@pytest.mark.parametrize("drift", [None, "static", "per-interval"])
@pytest.mark.parametrize("disc", [
    Discretization("donor"),
    Discretization("muscl", "minmod", "ssprk2"),
    Discretization("muscl", "vanleer", frozen_limiter=True),
    Discretization("muscl", "vanleer", "ssprk2", parallel=True),
], ids=["donor", "muscl-minmod", "muscl-vanleer-frozen", "muscl-vanleer-threaded"])
def test_control_effort_kernels_match_numpy_twin(rng, disc, drift):
    g = Grid(24, 20, 90.0, 82.51)
    K = 5
    w = {None: None, "static": rng.standard_normal((2,) + g.shape),
         "per-interval": rng.standard_normal((K, 2) + g.shape)}[drift]
    p = TransportProblem(g, 1 / 6, K, 6.0, drift=w, discretization=disc)
    u = rng.uniform(-6.0, 6.0, p.control_shape)
    phi = rng.random((K + 1,) + g.shape)
    eps = 0.3
    J, gphi, gu = ControlEffort(eps).value_and_derivative(phi, u, p)
    sch, lim, _ = disc.codes()
    c = 0.5 * eps * p.interval * g.cell_area
    Jr, gphi_r, gu_r = R.control_effort(phi[:-1], u, w, c, sch, lim, disc.frozen_limiter)
    assert abs(J - Jr) <= 1e-14 * abs(Jr)
    assert _rel(gphi[:-1], gphi_r) <= 1e-14
    assert np.all(gphi[-1] == 0)  # the final density is not charged
    assert _rel(gu, gu_r) <= 1e-14


def test_effort_of_a_uniform_drift_free_translation_is_the_kinetic_energy():
    """A constant control v on a unit-mass density charges (eps/2) T |v|^2 minus the walls."""
    g = Grid(16, 12, 8.0, 6.0)
    p = TransportProblem(g, 0.25, 4, 2.0)
    u = np.zeros(p.control_shape)
    u[:, 0] = 1.5
    phi = np.broadcast_to(g.uniform(), (5,) + g.shape).copy()
    J = ControlEffort(2.0).value(phi, u, p)
    # donor states of a uniform density are uniform; x faces: nx - 1 interior of nx + 1
    inner = (g.nx - 1) / g.nx
    assert J == pytest.approx(0.5 * 2.0 * p.horizon * 1.5**2 * inner, rel=1e-13)
