"""Hypothesis properties over random grids, velocity fields and densities.

* mass conservation and positivity of every scheme x limiter x stepper;
* the transpose identity ``<J dx, y> = <dx, J^T y>`` of every kernel pair, with
  the NumPy tangent maps of :mod:`adjointdoc._kernels.reference` against the
  Numba adjoints, on drawn shapes;
* invariance of the Monte Carlo detection probability under relabelling agents;
* lossless NetCDF round trip of solution datasets.

Examples are few (the kernels are compiled once per shape-independent
signature, so each example costs milliseconds) and deadlines are off, because
the first example of a kernel pays its JIT compilation.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from adjointdoc import pairs
from adjointdoc._kernels import transport as kt
from adjointdoc.grid import Grid
from adjointdoc.io import read_netcdf, solution_dataset, write_netcdf
from adjointdoc.montecarlo import detect_tracks
from adjointdoc.transport import Discretization, TransportProblem

PROPS = settings(max_examples=15, deadline=None,
                 suppress_health_check=[HealthCheck.too_slow])

DISCRETISATIONS = [(s, lim, stp) for s in ("donor", "muscl") for lim in ("minmod", "vanleer")
                   for stp in ("euler", "ssprk2") if not (s == "donor" and lim == "vanleer")]


@st.composite
def problems(draw, scheme="donor", limiter="minmod", stepper="euler"):
    """A random transport problem, initial density and admissible control."""
    nx = draw(st.integers(2, 12))
    ny = draw(st.integers(2, 12))
    Lx = draw(st.floats(0.5, 50.0))
    Ly = draw(st.floats(0.5, 50.0))
    K = draw(st.integers(1, 3))
    u_max = draw(st.floats(0.1, 10.0))
    interval = draw(st.floats(0.01, 1.0))
    cfl = draw(st.floats(0.1, 1.0))
    with_drift = draw(st.booleans())
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    g = Grid(nx, ny, Lx, Ly)
    drift = rng.uniform(-1, 1, (2, ny, nx)) * u_max if with_drift else None
    p = TransportProblem(g, interval, K, u_max, drift=drift,
                         discretization=Discretization(scheme, limiter, stepper, cfl))
    phi = rng.random(g.shape) * (rng.random(g.shape) < 0.7)  # zeros test positivity hardest
    phi[0, 0] += 1.0
    phi0 = g.normalize(phi)
    # disk-bounded control, so that |u_x|, |u_y| <= u_max
    u = rng.uniform(-1, 1, p.control_shape) * u_max / np.sqrt(2)
    return p, phi0, u


@pytest.mark.parametrize(("scheme", "limiter", "stepper"), DISCRETISATIONS)
def test_mass_conservation_and_positivity(scheme, limiter, stepper):
    @PROPS
    @given(problems(scheme, limiter, stepper))
    def check(case):
        p, phi0, u = case
        phi = p.forward(phi0, u)
        mass = p.grid.integrate(phi)
        np.testing.assert_allclose(mass, 1.0, rtol=0, atol=1e-12)
        # positivity to round-off: the CFL substeps keep every update a convex combination
        assert phi.min() >= -1e-14 * phi.max()

    check()


# ------------------------------------------------------------ transpose
#: the registered transport pairs (adjointdoc.pairs), drawn here at random shapes,
#: Courant numbers, velocity scales and substep counts
PAIRS = ["donor_step", "donor_step_parallel", "muscl_step/minmod", "muscl_step/vanleer",
         "muscl_step/vanleer/frozen", "muscl_step_parallel/vanleer", "substep/ssprk2/donor",
         "substep/ssprk2/muscl", "advance/euler/donor", "advance/ssprk2/muscl",
         "advance_threaded/ssprk2/muscl", "advance/ssprk2/muscl/stages",
         "advance_threaded/ssprk2/donor/stages"]


@pytest.mark.parametrize("name", PAIRS)
def test_transpose_identity(name):
    @PROPS
    @given(ny=st.integers(2, 11), nx=st.integers(2, 11), scale=st.floats(0.05, 2.0),
           cx=st.floats(0.01, 0.2), cy=st.floats(0.01, 0.2), nsub=st.integers(1, 4),
           seed=st.integers(0, 2**32 - 1))
    def check(ny, nx, scale, cx, cy, nsub, seed):
        lhs, rhs = pairs.PAIRS[name](np.random.default_rng(seed), ny=ny, nx=nx, scale=scale,
                                     cx=cx, cy=cy, nsub=nsub)
        assert abs(lhs - rhs) <= 1e-12 * max(1.0, abs(lhs), abs(rhs)), (lhs, rhs)

    check()


#: forward kernel of pairs.COVERS -> the property test that draws its shapes
PROPERTY_OF = {"donor_step": "donor_step", "donor_step_parallel": "donor_step_parallel",
               "muscl_step": "muscl_step", "muscl_step_parallel": "muscl_step_parallel",
               "substep": "substep", "advance": "advance", "advance_threaded": "advance_threaded",
               "cell_to_face": "test_cell_to_face_transpose",
               "faces_from_cells": "test_faces_from_cells_transpose",
               "face_states": "test_face_states_transpose",
               "effort_path": "test_effort_derivative_transpose",
               "effort_path_parallel": "test_effort_derivative_transpose"}


def test_every_registered_kernel_family_is_covered():
    """A forward kernel registered for the dot test also needs a property here."""

    covered = {p.split("/")[0] for p in PAIRS} | {k for k in PROPERTY_OF.values()
                                                   if k.startswith("test_")}
    missing = [k for k in pairs.COVERS if PROPERTY_OF.get(k) not in covered]
    assert missing == [], f"add a hypothesis transpose property for {missing}"


@PROPS
@given(ny=st.integers(2, 9), nx=st.integers(2, 9), drift=st.booleans(),
       seed=st.integers(0, 2**32 - 1))
def test_faces_from_cells_transpose(ny, nx, drift, seed):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((2, ny, nx))
    w = rng.standard_normal((2, ny, nx)) if drift else np.empty((0, 0, 0))
    ax, ay = np.empty((ny, nx + 1)), np.empty((ny + 1, nx))
    kt.faces_from_cells(u, w, ax, ay)
    # affine in u: the linear part is the map with the drift's faces removed
    if drift:
        wx, wy = np.empty_like(ax), np.empty_like(ay)
        kt.faces_from_cells(w, np.empty((0, 0, 0)), wx, wy)
        ax, ay = ax - wx, ay - wy
    bx, by = rng.standard_normal(ax.shape), rng.standard_normal(ay.shape)
    ub = np.empty_like(u)
    kt.faces_from_cells_adjoint(bx, by, ub, 0.5)
    lhs = float(np.sum(ax * bx) + np.sum(ay * by))
    assert abs(lhs - float(np.sum(u * ub))) <= 1e-12 * max(1.0, abs(lhs))


@PROPS
@given(ny=st.integers(1, 9), nx=st.integers(1, 9), which=st.integers(0, 3),
       seed=st.integers(0, 2**32 - 1))
def test_face_states_transpose(ny, nx, which, seed):

    scheme, limiter, frozen = [(kt.DONOR, kt.MINMOD, False), (kt.MUSCL, kt.MINMOD, False),
                               (kt.MUSCL, kt.VANLEER, False), (kt.MUSCL, kt.VANLEER, True)][which]
    lhs, rhs = pairs.face_states_pair(np.random.default_rng(seed), scheme, limiter, frozen, ny, nx)
    assert abs(lhs - rhs) <= 1e-12 * max(1.0, abs(lhs))


@PROPS
@given(K=st.integers(1, 3), ny=st.integers(1, 9), nx=st.integers(1, 9), muscl=st.booleans(),
       drift=st.booleans(), parallel=st.booleans(), seed=st.integers(0, 2**32 - 1))
def test_effort_derivative_transpose(K, ny, nx, muscl, drift, parallel, seed):

    lhs, rhs = pairs.effort_pair(np.random.default_rng(seed), kt.MUSCL if muscl else kt.DONOR,
                           parallel, drift, K, ny, nx)
    assert abs(lhs - rhs) <= 1e-12 * max(1.0, abs(lhs))


@PROPS
@given(lead=st.integers(1, 3), ny=st.integers(2, 9), nx=st.integers(2, 9),
       seed=st.integers(0, 2**32 - 1))
def test_cell_to_face_transpose(lead, ny, nx, seed):
    from adjointdoc.transport import cell_to_face, cell_to_face_adjoint

    rng = np.random.default_rng(seed)
    u = rng.standard_normal((lead, 2, ny, nx))
    ax, ay = cell_to_face(u)
    bx, by = rng.standard_normal(ax.shape), rng.standard_normal(ay.shape)
    lhs = float(np.sum(ax * bx) + np.sum(ay * by))
    rhs = float(np.sum(u * cell_to_face_adjoint(bx, by)))
    assert abs(lhs - rhs) <= 1e-12 * max(1.0, abs(lhs))


# ------------------------------------------------- relabelling the agents
@PROPS
@given(T=st.integers(2, 6), N=st.integers(1, 9), n=st.integers(1, 12), gamma=st.integers(1, 3),
       r=st.floats(0.5, 6.0), seed=st.integers(0, 2**32 - 1))
def test_detection_is_invariant_under_relabelling(T, N, n, gamma, r, seed):
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.1, 1.0, T))
    ax = rng.uniform(0, 20, (T, N))
    ay = rng.uniform(0, 20, (T, N))
    targets = {"t_start": rng.uniform(times[0] - 1, times[-1], n),
               "x0": rng.uniform(0, 20, (n, 2)), "theta": rng.uniform(0, 2 * np.pi, n),
               "speed": rng.uniform(1, 30, n)}
    p, se, counts = detect_tracks(ax, ay, times, targets, 1.0, r, gamma)
    perm = rng.permutation(N)
    p2, se2, counts2 = detect_tracks(ax[:, perm], ay[:, perm], times, targets, 1.0, r, gamma)
    assert p == p2 and se == se2
    np.testing.assert_array_equal(counts, counts2)


# ------------------------------------------------------ NetCDF round trip
@PROPS
@given(problems("muscl", "vanleer", "ssprk2"), st.booleans())
def test_netcdf_round_trip_is_identical(case, with_attrs):
    p, phi0, u = case
    attrs = {"scenario": {"nx": p.grid.nx, "name": "ü/∂ unicode"}, "seed": 7} if with_attrs else {}
    ds = solution_dataset(p, p.forward(phi0, u), u, **attrs)
    with tempfile.TemporaryDirectory() as d:
        path = write_netcdf(ds, Path(d) / "sol.nc")
        back = read_netcdf(path)
    # the file adds the CF global attributes; everything else comes back identical
    cf = {"Conventions", "title", "history", "source"}
    assert cf <= set(back.attrs) and back.attrs["title"] == ds.attrs["title"]
    assert back.drop_attrs(deep=False).identical(ds.drop_attrs(deep=False))
    assert {k: v for k, v in back.attrs.items() if k not in cf} == \
        {k: v for k, v in ds.attrs.items() if k != "title"}
