"""Land in the transport: closed coastal faces, the exact adjoint with them, land controls.

A land mask closes every face that touches land. The tests check mass and
emptiness of land for every scheme and stepper, the identity of an all-water
mask with no mask, dot tests of the forward/adjoint pairs with the face factors
and of the whole backward sweep, Taylor tests of the reduced functional, zero
land controls and derivatives in the optimisers, and an analytic pile-up at the
coast.
"""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from conftest import DISC_IDS, DISCS
from scipy.stats import binom

from adjointdoc._kernels import reference as R
from adjointdoc._kernels import transport as kt
from adjointdoc._kernels.faces import cell_to_face, open_faces
from adjointdoc.adjoint import ReducedFunctional, backward_sweep
from adjointdoc.controls import (
    costate_gradient,
    optimality_residual,
    project,
    prolong,
    restrict,
    speed,
    zero_on_land,
)
from adjointdoc.costate import continuous_costate, continuous_gradient
from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.objectives import ControlEffort, TerminalPotential, TrackingTerm
from adjointdoc.optimize import fbsm, lbfgsb, projected_gradient, projected_lbfgs
from adjointdoc.transport import Discretization, TransportProblem
from adjointdoc.verification import taylor_test

GRID = Grid(16, 14, 80.0, 70.0)
THREADS = [False, True]
THREAD_IDS = ["serial", "threaded"]


def coast(grid: Grid = GRID) -> np.ndarray:
    """An irregular mask: an island with a cape, a ragged strip along the east wall and a
    spit from the south wall."""
    ny, nx = grid.shape
    land = np.zeros(grid.shape, bool)
    land[5:8, 6:9] = True
    land[6, 5] = True
    land[:, nx - 2:] = True
    land[3:6, nx - 3] = True
    land[0:2, 3] = True
    return land


def water_density(grid: Grid, land: np.ndarray, rng) -> np.ndarray:
    phi = rng.random(grid.shape) + 0.3
    phi[land] = 0.0
    return grid.normalize(phi)


def make_problem(disc: Discretization, land, *, grid: Grid = GRID, K: int = 4,
                 interval: float = 0.5, drift: bool = True, seed: int = 0) -> TransportProblem:
    w = np.random.default_rng(seed).uniform(-0.5, 0.5, (2,) + grid.shape) if drift else None
    return TransportProblem(grid, interval, K, 6.0, drift=w, discretization=disc, land=land)


def generic_control(p: TransportProblem, rng) -> np.ndarray:
    return rng.uniform(-0.65, 0.65, p.control_shape) * p.speed_bound


def objective(grid: Grid):
    X, Y = grid.mesh()
    return (TrackingTerm(grid.gaussian((30.0, 40.0), 150.0)) + ControlEffort(0.05)
            + 0.5 * TerminalPotential(((X - 20.0) ** 2 + (Y - 50.0) ** 2) / 1000.0))


def seeded(*parts) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32("/".join(map(str, parts)).encode()))


# ------------------------------------------------------------------ the problem

def test_mask_is_validated_and_stored_read_only():
    land = coast()
    p = TransportProblem(GRID, 0.5, 2, 6.0, land=land)
    assert p.land.dtype == bool and not p.land.flags.writeable
    land[0, 0] = True  # the caller's array is not the problem's
    assert not p.land[0, 0]
    assert p.n_land == int(coast().sum()) and p.describe()["land_cells"] == p.n_land
    ox, oy = p.face_factors
    assert np.array_equal(ox, open_faces(coast())[0]) and np.array_equal(oy, open_faces(coast())[1])
    q = TransportProblem(GRID, 0.5, 2, 6.0)
    assert q.land is None and q.face_factors is None and q.n_land == 0
    assert "land_cells" not in q.describe()
    p01 = TransportProblem(GRID, 0.5, 2, 6.0, land=coast().astype(int))
    assert np.array_equal(p01.land, coast())
    with pytest.raises(ShapeError, match=r"land has shape \(16, 14\)"):
        TransportProblem(GRID, 0.5, 2, 6.0, land=coast().T)
    with pytest.raises(ValidationError, match="covers every cell"):
        TransportProblem(GRID, 0.5, 2, 6.0, land=np.ones(GRID.shape, bool))


def test_check_density_refuses_mass_on_land():
    p = TransportProblem(GRID, 0.5, 2, 6.0, land=coast())
    phi0 = GRID.uniform()  # mass everywhere, land included
    n = p.n_land
    share = n / GRID.nx / GRID.ny
    with pytest.raises(ValidationError) as err:
        p.check_density(phi0)
    msg = str(err.value)
    assert f"mass {share:.6g}" in msg and f"on {n} of the {n} land cells" in msg
    assert "zero it on land and renormalise" in msg
    good = phi0.copy()
    good[p.land] = 0.0
    assert np.array_equal(p.check_density(GRID.normalize(good)), GRID.normalize(good))


def test_faces_are_closed_at_the_coast_for_the_control_and_the_drift(rng):
    p = make_problem(Discretization(), coast())
    u = generic_control(p, rng)
    ax, ay = p.faces(u)
    ox, oy = open_faces(coast())
    rx, ry = cell_to_face(p.velocity(u))
    assert np.array_equal(ax, rx * ox) and np.array_equal(ay, ry * oy)
    assert np.all(ax[:, ox == 0] == 0) and np.all(ay[:, oy == 0] == 0)
    for k in range(p.n_intervals):  # the kernel adds the drift's average to the control's
        bx, by = p.faces_at(u, k)
        assert np.allclose(bx, ax[k], rtol=0, atol=1e-14) and np.all(bx[ox == 0] == 0)
        assert np.allclose(by, ay[k], rtol=0, atol=1e-14) and np.all(by[oy == 0] == 0)


@pytest.mark.parametrize("parallel", THREADS, ids=THREAD_IDS)
@pytest.mark.parametrize("disc", DISCS, ids=DISC_IDS)
def test_mass_on_water_is_conserved_and_land_stays_empty(disc, parallel):
    rng = seeded("mass", disc, parallel)
    d = Discretization(disc.scheme, disc.limiter, disc.stepper, parallel=parallel)
    land = coast()
    p = make_problem(d, land, K=5)
    assert p.substeps > 1
    phi0 = water_density(GRID, land, rng)
    u = generic_control(p, rng)
    sub = np.empty((p.n_intervals, p.substeps) + GRID.shape)
    stg = np.empty_like(sub)
    phi = p.forward(phi0, u, substeps=sub, stages=stg)
    mass = GRID.integrate(phi)
    assert np.max(np.abs(mass - 1.0)) <= 1e-13
    assert np.max(phi[:, land]) == 0.0 and np.min(phi) >= 0.0
    assert np.max(sub[:, :, land]) == 0.0  # every substep, not only the boundaries
    if d.stepper == "ssprk2":
        assert np.max(stg[:, :, land]) == 0.0
    # the same problem without the mask moves mass onto land: the mask is what stops it
    free = TransportProblem(GRID, p.interval, p.n_intervals, p.speed_bound, drift=p.drift,
                            discretization=d)
    assert np.max(free.forward(phi0, u)[:, land]) > 1e-4


@pytest.mark.parametrize("disc", DISCS, ids=DISC_IDS)
def test_all_water_mask_is_bit_identical_to_no_mask(disc):
    rng = seeded("water", disc)
    water = np.zeros(GRID.shape, bool)
    p = make_problem(disc, None)
    pw = make_problem(disc, water)
    assert pw.describe()["land_cells"] == 0
    phi0 = water_density(GRID, water, rng)
    u = generic_control(p, rng)
    assert np.array_equal(p.forward(phi0, u), pw.forward(phi0, u))
    J, Jw = ReducedFunctional(p, phi0, objective(GRID)), ReducedFunctional(pw, phi0,
                                                                            objective(GRID))
    v, du = J.value_and_derivative(u)
    vw, duw = Jw.value_and_derivative(u)
    assert v == vw and np.array_equal(du, duw)


# ------------------------------------------------------------------ dot tests

CX, CY = 0.09, 0.07


def masked_inputs(rng, land):
    """A linearisation point on the closed faces of ``land`` and the tangents, cotangent."""
    ny, nx = land.shape
    ox, oy = open_faces(land)
    phi = rng.random((ny, nx)) + 0.1
    phi[land] = 0.0
    ax = rng.standard_normal((ny, nx + 1)) * 0.5 * ox
    ay = rng.standard_normal((ny + 1, nx)) * 0.5 * oy
    dphi = rng.standard_normal((ny, nx))
    dax, day = rng.standard_normal(ax.shape), rng.standard_normal(ay.shape)
    lam = rng.standard_normal((ny, nx))
    return phi, ax, ay, dphi, dax, day, lam, ox, oy


def relative(lhs, rhs):
    return abs(lhs - rhs) / abs(lhs)


STEP_CASES = [(kt.DONOR, kt.MINMOD, False), (kt.MUSCL, kt.MINMOD, False),
              (kt.MUSCL, kt.VANLEER, False), (kt.MUSCL, kt.VANLEER, True)]
STEP_IDS = ["donor", "muscl-minmod", "muscl-vanleer", "muscl-vanleer-frozen"]


@pytest.mark.parametrize("parallel", THREADS, ids=THREAD_IDS)
@pytest.mark.parametrize("scheme,limiter,frozen", STEP_CASES, ids=STEP_IDS)
def test_dot_step_kernels_with_face_factors(scheme, limiter, frozen, parallel):
    """``(dphi, da) -> E'(phi, o a)[dphi, o da]`` against ``(E^T lam, o a_bar)``."""
    rng = seeded("step", scheme, limiter, frozen, parallel)
    phi, ax, ay, dphi, dax, day, lam, ox, oy = masked_inputs(rng, coast())
    tl = R.euler_step_tlm(phi, ax, ay, dphi, ox * dax, oy * day, CX, CY, scheme, limiter, frozen)
    pb, axb, ayb = np.empty_like(phi), np.zeros_like(ax), np.zeros_like(ay)
    if scheme == kt.DONOR:
        f = kt.donor_step_adjoint_parallel if parallel else kt.donor_step_adjoint
        f(phi, ax, ay, lam, CX, CY, pb, axb, ayb, None, 1.0, False)
    else:
        f = kt.muscl_step_adjoint_parallel if parallel else kt.muscl_step_adjoint
        f(phi, ax, ay, lam, CX, CY, limiter, frozen, pb, axb, ayb, np.empty((0, 0)), 1.0, False)
    lhs = float(np.sum(tl * lam))
    rhs = float(np.sum(dphi * pb) + np.sum(dax * ox * axb) + np.sum(day * oy * ayb))
    assert relative(lhs, rhs) <= 1e-12


@pytest.mark.parametrize("stepper", [kt.EULER, kt.SSPRK2], ids=["euler", "ssprk2"])
@pytest.mark.parametrize("scheme,limiter,frozen", STEP_CASES, ids=STEP_IDS)
def test_dot_substep_with_face_factors(scheme, limiter, frozen, stepper):
    rng = seeded("substep", scheme, limiter, frozen, stepper)
    phi, ax, ay, dphi, dax, day, lam, ox, oy = masked_inputs(rng, coast())
    tl = R.substep_tlm(phi, ax, ay, dphi, ox * dax, oy * day, CX, CY, scheme, limiter, stepper,
                       frozen)
    pb, axb, ayb = np.empty_like(phi), np.zeros_like(ax), np.zeros_like(ay)
    kt.substep_adjoint(phi, ax, ay, lam, CX, CY, scheme, limiter, stepper, frozen, pb, axb, ayb,
                       np.empty_like(phi), np.empty_like(phi))
    lhs = float(np.sum(tl * lam))
    rhs = float(np.sum(dphi * pb) + np.sum(dax * ox * axb) + np.sum(day * oy * ayb))
    assert relative(lhs, rhs) <= 1e-12


@pytest.mark.parametrize("stages", [False, True], ids=["recomputed", "stages"])
@pytest.mark.parametrize("threaded", THREADS, ids=THREAD_IDS)
@pytest.mark.parametrize("disc", DISCS, ids=DISC_IDS)
def test_dot_advance_with_face_factors(disc, threaded, stages):
    """Three substeps on closed faces, the advance kernels against the chained tangent."""
    rng = seeded("advance", disc, threaded, stages)
    sch, lim, stp = disc.codes()
    phi, ax, ay, dphi, dax, day, lam, ox, oy = masked_inputs(rng, coast())
    nsub = 3
    p_, dp = phi, dphi
    for _ in range(nsub):
        dp = R.substep_tlm(p_, ax, ay, dp, ox * dax, oy * day, CX, CY, sch, lim, stp)
        p_ = R.substep(p_, ax, ay, CX, CY, sch, lim, stp)
    store = np.empty((nsub,) + phi.shape)
    stg = np.empty(((nsub if stages else 0),) + phi.shape)
    out = np.empty_like(phi)
    fwd = kt.advance_threaded if threaded else kt.advance
    bwd = kt.advance_adjoint_threaded if threaded else kt.advance_adjoint
    fwd(phi, ax, ay, CX, CY, nsub, sch, lim, stp, out, store, stg)
    assert np.max(np.abs(out - p_)) <= 1e-14 and np.max(out[coast()]) == 0.0
    pb, axb, ayb = np.empty_like(phi), np.zeros_like(ax), np.zeros_like(ay)
    bwd(store, ax, ay, lam, CX, CY, sch, lim, stp, False, pb, axb, ayb, stg,
        np.zeros_like(phi), True, True)
    lhs = float(np.sum(dp * lam))
    rhs = float(np.sum(dphi * pb) + np.sum(dax * ox * axb) + np.sum(day * oy * ayb))
    assert relative(lhs, rhs) <= 1e-12


@pytest.mark.parametrize("parallel", THREADS, ids=THREAD_IDS)
def test_dot_donor_step_on_cell_velocities_with_face_factors(parallel):
    """The land replacement of the fused cell-level kernel: ``u -> o A(u)``, a donor step,
    and back through ``A^T (o .)`` with ``faces_from_cells_adjoint``."""
    rng = seeded("cells", parallel)
    land = coast()
    ny, nx = land.shape
    ox, oy = open_faces(land)
    phi = rng.random((ny, nx)) + 0.1
    phi[land] = 0.0
    u, du = rng.standard_normal((2, 2, ny, nx))
    dphi, lam = rng.standard_normal((2, ny, nx))
    ax, ay = np.empty((ny, nx + 1)), np.empty((ny + 1, nx))
    kt.faces_from_cells(u, np.empty((0, 0, 0)), ax, ay)
    ax *= ox
    ay *= oy
    dax, day = cell_to_face(du)
    tl = R.euler_step_tlm(phi, ax, ay, dphi, ox * dax, oy * day, CX, CY, kt.DONOR, kt.MINMOD)
    pb, axb, ayb = np.empty_like(phi), np.empty_like(ax), np.empty_like(ay)
    f = kt.donor_step_adjoint_parallel if parallel else kt.donor_step_adjoint
    f(phi, ax, ay, lam, CX, CY, pb, axb, ayb, None, 1.0, True)
    ub = np.empty_like(u)
    assert np.isfinite(kt.faces_from_cells_adjoint(axb * ox, ayb * oy, ub, 0.5))
    lhs = float(np.sum(tl * lam))
    rhs = float(np.sum(dphi * pb) + np.sum(du * ub))
    assert relative(lhs, rhs) <= 1e-12
    assert np.all(ub[:, land] == 0.0)  # a land cell reaches no open face


def test_dot_face_map_with_factors(rng):
    """``u -> o A(u)`` (``faces_from_cells`` times the factors) and ``A^T (o b)``."""
    land = coast()
    ox, oy = open_faces(land)
    u = rng.standard_normal((2,) + land.shape)
    ax, ay = np.empty(ox.shape), np.empty(oy.shape)
    kt.faces_from_cells(u, np.empty((0, 0, 0)), ax, ay)
    bx, by = rng.standard_normal(ox.shape), rng.standard_normal(oy.shape)
    ub = np.empty_like(u)
    kt.faces_from_cells_adjoint(ox * bx, oy * by, ub, 0.5)
    lhs = float(np.sum(ox * ax * bx) + np.sum(oy * ay * by))
    assert relative(lhs, float(np.sum(u * ub))) <= 1e-13


def path_tangent(p: TransportProblem, phi0, u, dphi0, du):
    """Tangent of the whole path ``phi_0..phi_K`` by the NumPy twins on the closed faces."""
    g = p.grid
    sch, lim, stp = p.discretization.codes()
    ax, ay = p.faces(u)
    dax, day = cell_to_face(du)
    dax *= p.face_factors[0]
    day *= p.face_factors[1]
    cx, cy = p.dt / g.dx, p.dt / g.dy
    out = [dphi0]
    cur, d = phi0, dphi0
    for k in range(p.n_intervals):
        for _ in range(p.substeps):
            d = R.substep_tlm(cur, ax[k], ay[k], d, dax[k], day[k], cx, cy, sch, lim, stp,
                              p.discretization.frozen_limiter)
            cur = R.substep(cur, ax[k], ay[k], cx, cy, sch, lim, stp)
        out.append(d)
    return np.array(out)


SWEEP_CASES = [(d, par, True, 0.5) for d in DISCS for par in THREADS] + [
    (Discretization("donor", stepper="euler", parallel=par), par, False, 0.25)
    for par in THREADS]
SWEEP_IDS = [f"{d.scheme}-{d.limiter}-{d.stepper}-{'threaded' if par else 'serial'}"
             + ("" if drift else "-one-substep-no-drift") for d, par, drift, _ in SWEEP_CASES]


@pytest.mark.parametrize("disc,parallel,drift,interval", SWEEP_CASES, ids=SWEEP_IDS)
def test_dot_backward_sweep_with_land(disc, parallel, drift, interval, monkeypatch):
    """``sum_k <dphi_k, src_k> = <du, u_bar> + <dphi_0, lam_0>`` for the whole sweep, with
    the path tangent from the NumPy twins; one donor substep without drift, which would
    take the fused cell-level kernel, takes the face-by-face pass instead."""
    calls = []
    for name in ("donor_step_adjoint_cells", "donor_step_adjoint_cells_parallel"):
        fused = getattr(kt, name)
        monkeypatch.setattr(kt, name, lambda *a, f=fused: calls.append(1) or f(*a))
    rng = seeded("sweep", disc, parallel, drift)
    d = Discretization(disc.scheme, disc.limiter, disc.stepper, parallel=parallel)
    land = coast()
    p = make_problem(d, land, K=3, interval=interval, drift=drift)
    if not drift:
        assert p.substeps == 1
    phi0 = water_density(GRID, land, rng)
    u = generic_control(p, rng)
    phi = p.forward(phi0, u)
    src = rng.standard_normal(phi.shape)
    du = zero_on_land(rng.standard_normal(u.shape), land)
    dphi0 = rng.standard_normal(GRID.shape)
    lam0 = np.empty(GRID.shape)
    lam, ub = backward_sweep(p, phi, u, src, initial=lam0)
    assert not calls
    assert np.all(ub[:, :, land] == 0.0)
    assert np.array_equal(lam0, lam[0])
    lhs = float(np.sum(path_tangent(p, phi0, u, dphi0, du) * src))
    rhs = float(np.sum(du * ub) + np.sum(dphi0 * lam[0]))
    assert relative(lhs, rhs) <= 1e-12


# ------------------------------------------------------------------ Taylor tests

@pytest.mark.parametrize("disc", DISCS, ids=DISC_IDS)
def test_taylor_reduced_functional_in_u_with_land(disc):
    rng = seeded("taylor-u", disc)
    land = coast()
    p = make_problem(disc, land, K=4)
    phi0 = water_density(GRID, land, rng)
    J = ReducedFunctional(p, phi0, objective(GRID))
    u = generic_control(p, rng)
    d = zero_on_land(rng.uniform(-1.0, 1.0, u.shape), land)
    r = taylor_test(J, u, d)
    assert r.used.sum() >= 3, r.summary()
    assert 2.1 >= r.rate >= 1.9, (r.summary(), r.remainders)


@pytest.mark.parametrize("disc", DISCS, ids=DISC_IDS)
def test_taylor_reduced_functional_in_phi0_with_land(disc):
    rng = seeded("taylor-phi0", disc)
    land = coast()
    p = make_problem(disc, land, K=4)
    phi0 = water_density(GRID, land, rng)
    J = ReducedFunctional(p, phi0, TrackingTerm(GRID.gaussian((30.0, 40.0), 150.0))
                          + ControlEffort(0.05))
    u = generic_control(p, rng)
    # a direction on water of zero mass: every point of the test is a valid density
    d = rng.uniform(-1.0, 1.0, GRID.shape)
    d[land] = 0.0
    d[~land] -= d[~land].mean()

    def value(x):
        J.set_initial(x)
        return J.value(u)

    def derivative(x):
        J.set_initial(x)
        return J.value_and_derivatives(u)[2]

    r = taylor_test(value, phi0, d, derivative=derivative)
    assert r.used.sum() >= 3, r.summary()
    assert 2.1 >= r.rate >= 1.9, (r.summary(), r.remainders)


# ------------------------------------------------------------- land controls

def test_reduced_derivative_is_exactly_zero_on_land(rng):
    land = coast()
    p = make_problem(Discretization("muscl", "vanleer", "ssprk2"), land)
    phi0 = water_density(GRID, land, rng)
    u = generic_control(p, rng)  # nonzero on land too: those controls reach no open face
    J = ReducedFunctional(p, phi0, objective(GRID))
    _, du = J.value_and_derivative(u)
    assert np.all(du[:, :, land] == 0.0) and np.any(du[:, :, ~land] != 0.0)
    # and the controls of land cells do not change J
    assert J.value(zero_on_land(u, land)) == J.value(u)
    # the effort alone: charged on the open faces only, so zero on land by construction;
    # the kernel without the mask charges the coastal faces and is not
    phi = p.forward(phi0, u)
    eff = ControlEffort(0.05)
    _, _, de = eff.value_and_derivative(phi, u, p)
    assert np.all(de[:, :, land] == 0.0)
    free = TransportProblem(GRID, p.interval, p.n_intervals, p.speed_bound, drift=p.drift,
                            discretization=p.discretization)
    _, _, de_free = eff.value_and_derivative(phi, u, free)
    assert np.max(np.abs(de_free[:, :, land])) > 1e-6


def test_effort_on_open_faces_matches_a_numpy_reference(rng):
    """``c sum S (o a)^2`` with the upwind states of the closed transport faces."""
    land = coast()
    for disc in (Discretization("donor"), Discretization("muscl", "vanleer", "ssprk2")):
        p = make_problem(disc, land)
        sch, lim, _ = disc.codes()
        phi = p.forward(water_density(GRID, land, rng), generic_control(p, rng))
        u = generic_control(p, rng)
        c = 0.5 * 0.3 * p.interval * GRID.cell_area
        ox, oy = p.face_factors
        ax, ay = cell_to_face(u)
        vx, vy = p.faces(u)
        sx, sy = R.upwind_states(phi[:-1], vx, vy, sch, lim)
        ref = c * float(np.sum(sx * (ax * ox)[..., 1:-1] ** 2)
                        + np.sum(sy * (ay * oy)[..., 1:-1, :] ** 2))
        J, _, _ = ControlEffort(0.3).value_and_derivative(phi, u, p)
        assert J == pytest.approx(ref, rel=1e-13)


def test_projection_and_grid_maps_keep_land_controls_zero(rng):
    land = coast()
    u = rng.uniform(-9.0, 9.0, (3, 2) + GRID.shape)
    for kind in ("disk", "box"):
        v = project(u, 6.0, kind, land=land)
        assert np.all(v[:, :, land] == 0.0)
        assert np.array_equal(v[:, :, ~land], project(u, 6.0, kind)[:, :, ~land])
    assert np.max(speed(project(u, 6.0, land=land))) <= 6.0 * (1 + 1e-15)
    z = zero_on_land(u, land)
    assert z is not u and np.all(z[:, :, land] == 0) and np.array_equal(z[:, :, ~land],
                                                                        u[:, :, ~land])
    assert zero_on_land(u, None) is u
    with pytest.raises(ValidationError, match="pass the mask of the grid"):
        zero_on_land(u, land.T)
    coarse = Grid(8, 7, GRID.Lx, GRID.Ly)
    c_land = restrict(land.astype(float), GRID, coarse) > 0.5
    uc = restrict(u, GRID, coarse, land=c_land)
    assert np.all(uc[:, :, c_land] == 0.0)
    assert np.array_equal(uc[:, :, ~c_land], restrict(u, GRID, coarse)[:, :, ~c_land])
    uf = prolong(uc, coarse, GRID, land=land)
    assert np.all(uf[:, :, land] == 0.0)
    assert np.array_equal(uf[:, :, ~land], prolong(uc, coarse, GRID)[:, :, ~land])


SMALL = Grid(12, 10, 60.0, 50.0)


def small_land() -> np.ndarray:
    land = np.zeros(SMALL.shape, bool)
    land[4:6, 4:7] = True
    land[:, -1] = True
    land[7:, -2] = True
    return land


def small_functional(disc=None):
    land = small_land()
    p = TransportProblem(SMALL, 0.5, 3, 6.0, discretization=disc or Discretization(),
                         drift=np.full((2,) + SMALL.shape, 0.3), land=land)
    phi0 = SMALL.gaussian((20.0, 20.0), 80.0)
    phi0[land] = 0.0
    obj = TrackingTerm(SMALL.gaussian((40.0, 30.0), 60.0)) + ControlEffort(0.05)
    return ReducedFunctional(p, SMALL.normalize(phi0), obj), land


RUNS = {
    "projected_lbfgs": lambda J, u0: projected_lbfgs(J, u0, maxiter=5),
    "projected_gradient": lambda J, u0: projected_gradient(J, u0, maxiter=5),
    "fbsm": lambda J, u0: fbsm(J, u0, maxiter=5),
    "lbfgsb": lambda J, u0: lbfgsb(J, u0, maxiter=5),
}


@pytest.mark.filterwarnings("ignore:lbfgsb bounds each component")
@pytest.mark.parametrize("method", sorted(RUNS))
def test_optimisers_keep_land_controls_zero(method, rng):
    J, land = small_functional()
    u0 = rng.uniform(-4.0, 4.0, J.shape)  # a start that moves land controls too
    res = RUNS[method](J, u0)
    assert np.all(res.u[:, :, land] == 0.0)
    bound = 6.0 * (1 + 1e-12)
    if method == "lbfgsb":
        assert np.max(np.abs(res.u)) <= bound
    else:
        assert np.max(speed(res.u)) <= bound
    h = res.history["objective"]
    assert len(h) > 1 and h[-1] < h[0]
    _, d = J.value_and_derivative(res.u)
    assert np.all(d[:, :, land] == 0.0)
    # the residual is that of the water cells alone
    w = J.problem.l2_weight
    water = ~land
    r_water = optimality_residual((d / w)[:, :, water][..., None], res.u[:, :, water][..., None],
                                  6.0, "box" if method == "lbfgsb" else "disk", weight=w)
    assert res.history["residual"][-1] == pytest.approx(r_water, rel=1e-12)


def test_lbfgs_pairs_from_elsewhere_act_on_water_only(rng):
    J, land = small_functional()
    pairs = [(rng.standard_normal(J.shape), rng.standard_normal(J.shape)) for _ in range(3)]
    pairs = [(s, s + 0.1 * y) for s, y in pairs]  # <s, y> > 0: kept
    kept = [(s.copy(), y.copy()) for s, y in pairs]
    res = projected_lbfgs(J, np.zeros(J.shape), maxiter=3, pairs=pairs)
    assert np.all(res.u[:, :, land] == 0.0)
    assert all(np.array_equal(a, b) for (a, _), (b, _) in zip(pairs, kept, strict=True))


# ------------------------------------------------------------------ the coast

@pytest.mark.parametrize("disc", [Discretization("donor"), Discretization("muscl", "minmod"),
                                  Discretization("muscl", "vanleer", "ssprk2")],
                         ids=["donor", "muscl-minmod", "muscl-vanleer-ssprk2"])
def test_mass_against_the_coast_stays_put(disc):
    """All the mass in the water cells next to a coast, pushed at the land: nothing moves.

    Every face into land is closed and the upstream cells are empty (their upwind states
    and limited slopes are zero), so ``phi_K = phi_0`` exactly.
    """
    land = coast()
    ny, nx = GRID.shape
    east = np.array([nx - 1 - np.argmax(~land[j, ::-1]) for j in range(ny)])  # last water
    phi0 = np.zeros(GRID.shape)
    phi0[np.arange(ny), east] = 1.0 + np.arange(ny) % 3
    p = TransportProblem(GRID, 0.5, 4, 6.0, discretization=disc, land=land,
                         drift=np.stack([np.full(GRID.shape, 0.5), np.zeros(GRID.shape)]))
    u = np.zeros(p.control_shape)
    u[:, 0] = 5.0
    phi = p.forward(GRID.normalize(phi0), u)
    assert np.array_equal(phi[-1], phi[0])


def test_density_piles_up_at_a_ragged_coast_as_the_binomial_law_says():
    """Donor cell, Euler, a uniform eastward velocity (half control, half drift) and none in
    y: each row is a chain in which a cell passes the share ``c = a dt / dx`` of its mass on
    per substep, and the last water cell before the coast keeps all it gets. After n
    substeps the coastal cell of a row that started d cells upstream holds its row's mass
    times ``P(Binomial(n, c) >= d)``, and no mass is ever on land."""
    land = np.zeros(GRID.shape, bool)
    ny, nx = GRID.shape
    coast_col = np.array([nx - 3 - (j % 4) for j in range(ny)])  # a ragged east coast
    for j in range(ny):
        land[j, coast_col[j] + 1:] = True
    start = 6
    phi0 = np.zeros(GRID.shape)
    phi0[:, start] = 1.0 + 0.1 * np.arange(ny)
    phi0 = GRID.normalize(phi0)
    a = 5.0
    drift = np.stack([np.full(GRID.shape, a / 2), np.zeros(GRID.shape)])
    p = TransportProblem(GRID, 0.5, 16, 6.0, drift=drift, land=land,
                         discretization=Discretization("donor", stepper="euler"))
    u = np.zeros(p.control_shape)
    u[:, 0] = a / 2
    phi = p.forward(phi0, u)
    c = a * p.dt / GRID.dx
    for k in range(p.n_intervals + 1):
        assert np.max(phi[k][land]) == 0.0
        n = k * p.substeps
        want = phi0[:, start] * binom.sf(coast_col - start - 1, n, c)
        got = phi[k][np.arange(ny), coast_col]
        assert np.max(np.abs(got - want)) <= 1e-13 * np.max(phi0)
    assert GRID.integrate(phi[-1]) == pytest.approx(1.0, abs=1e-14)
    assert np.sum(phi[-1][np.arange(ny), coast_col]) * GRID.cell_area > 0.5  # it piled up


# ------------------------------------------------------------ continuous costate

def test_costate_gradient_stops_at_the_coast(rng):
    land = coast()
    X, Y = GRID.mesh()
    lam = 0.3 * X - 0.7 * Y + 2.0  # linear: every one-sided difference is exact
    g = costate_gradient(lam, GRID, land)
    assert np.all(g[:, land] == 0.0)
    ox, oy = open_faces(land)
    open_x = (ox[:, :-1] + ox[:, 1:]) > 0
    open_y = (oy[:-1] + oy[1:]) > 0
    assert np.allclose(g[0][~land & open_x], 0.3, rtol=0, atol=1e-13)
    assert np.allclose(g[1][~land & open_y], -0.7, rtol=0, atol=1e-13)
    # lam on land does not reach the water cells
    lam2 = lam.copy()
    lam2[land] = rng.standard_normal(int(land.sum())) * 1e3
    assert np.allclose(costate_gradient(lam2, GRID, land), g, rtol=0, atol=1e-12)
    # and without land it is the central difference of the no-mask branch
    water = np.zeros(GRID.shape, bool)
    field = rng.standard_normal(GRID.shape)
    assert np.allclose(costate_gradient(field, GRID, water), costate_gradient(field, GRID),
                       rtol=0, atol=1e-14)


def test_continuous_costate_and_gradient_with_land(rng):
    """The continuous costate sees the coast as a wall, and its gradient, zero on land, points
    the way of the exact discrete one on water."""
    land = coast()
    p = make_problem(Discretization("donor"), land, K=4)
    phi0 = water_density(GRID, land, rng)
    u = generic_control(p, rng) * 0.3
    obj = objective(GRID)
    phi = p.forward(phi0, u)
    _, dphi, _ = obj.value_and_derivative(phi, u, p)
    for form in ("corrected", "seed"):
        lam = continuous_costate(p, u, dphi, form=form)
        assert np.all(np.isfinite(lam))
    gc = continuous_gradient(p, phi0, u, obj)
    assert np.all(gc[:, :, land] == 0.0)
    gd = ReducedFunctional(p, phi0, obj).gradient(u)
    cos = np.sum(gc * gd) / (np.linalg.norm(gc) * np.linalg.norm(gd))
    assert cos > 0.8, cos
