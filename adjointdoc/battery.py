"""Built-in verification problems run by ``adjointdoc verify``.

Each check returns a row ``{"check", "value", "threshold", "passed"}``; the
threshold is an upper bound unless the check name says ``>=`` or gives a range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from adjointdoc.adjoint import ReducedFunctional
from adjointdoc.choices import SCHEMES
from adjointdoc.costate import continuous_costate, continuous_gradient
from adjointdoc.detection import TargetModel, TrackDetectionObjective
from adjointdoc.doc import doc_functional
from adjointdoc.grid import Grid
from adjointdoc.objectives import (
    ControlEffort,
    TerminalPotential,
    TerminalTrackingTerm,
    TrackingTerm,
)
from adjointdoc.optimize import projected_lbfgs
from adjointdoc.scenario import Scenario
from adjointdoc.transport import Discretization, TransportProblem
from adjointdoc.verification import dot_test, fit_order, taylor_test

__all__ = ["run_battery", "BatterySize", "smooth_control", "generic_point", "generic_taylor_rows",
           "contraction_problem", "lq_problem"]


@dataclass(frozen=True)
class BatterySize:
    """How much of the battery runs: one frozen object instead of a ``quick`` flag.

    Parameters
    ----------
    taylor_discretizations : int
        The first this many discretizations of the Taylor checks (of four).
    generic_points : int
        Random points per Taylor check at generic (kink-free or kink-crossing) controls.
    costate_grids : tuple of int
        Grid sizes of the costate convergence check.
    lq_grids : tuple of int
        Grid sizes of the LQ closed-form check (empty: skipped).
    lq_maxiter : int
        Optimiser iterations of the LQ check.
    """

    taylor_discretizations: int = 4
    generic_points: int = 20
    costate_grids: tuple = (32, 64, 128)
    lq_grids: tuple = (24, 40)
    lq_maxiter: int = 300

    @classmethod
    def full(cls) -> BatterySize:
        """Every check (``adjointdoc verify``)."""
        return cls()

    @classmethod
    def quick(cls) -> BatterySize:
        """The smoke run (``adjointdoc verify --quick``): no LQ check, fewer Taylor cases."""
        return cls(taylor_discretizations=2, generic_points=3, costate_grids=(32, 64),
                   lq_grids=(), lq_maxiter=150)


def _row(check, value, threshold, passed):
    return {"check": check, "value": float(value), "threshold": float(threshold),
            "passed": bool(passed)}


def smooth_control(problem: TransportProblem, rng) -> np.ndarray:
    """A random control whose face velocities keep one sign per interval and component.

    Upwinding is piecewise linear in the face velocity; a random control with
    sign changes puts faces at the kink ``a = 0``, where a finite-step Taylor
    remainder is only O(h). Away from the kinks the discrete J is smooth.
    """
    sign = rng.choice([-1.0, 1.0], size=(problem.n_intervals, 2, 1, 1))
    return sign * rng.uniform(0.2, 0.6, problem.control_shape) * problem.speed_bound


def taylor_point(problem: TransportProblem, rng, phi0: np.ndarray):
    """A Taylor-test point ``(phi0, u)`` at which the discrete J is differentiable.

    Donor cell: ``phi0`` as given and a cell-wise random :func:`smooth_control`.

    MUSCL: the limiters switch branch (minmod where ``|d-| = |d+|``, van Leer at
    every local extremum), so a finite-step remainder at a generic state picks
    up O(h) jumps. The test then uses a monotone density (an exponential ramp,
    ``|d-| < |d+|`` strictly everywhere) under a control that is random per
    interval and component but uniform in space and directed up the ramp, which
    keeps the density monotone along the whole Taylor path.
    """
    if problem.discretization.scheme == "donor":
        return phi0, smooth_control(problem, rng)
    g = problem.grid
    X, Y = g.mesh()
    # doubling per cell: the depleting wall cell can never bring |d-| up to |d+|
    ramp = g.normalize(np.exp(np.log(2.0) * (X / g.dx + Y / g.dy)))
    u = np.ones(problem.control_shape)
    u *= rng.uniform(0.2, 0.6, (problem.n_intervals, 2, 1, 1)) * problem.speed_bound
    return ramp, u


def _smooth_field(grid: Grid, rng, lead: tuple, modes: int = 4) -> np.ndarray:
    """Sum of ``modes`` random separable cosines per leading index, shape lead + (ny, nx)."""
    X, Y = grid.mesh()
    out = np.zeros(lead + grid.shape)
    for idx in np.ndindex(*lead):
        for _ in range(modes):
            kx, ky = rng.uniform(0.5, 3.0, 2) * 2 * np.pi / np.array([grid.Lx, grid.Ly])
            px, py = rng.uniform(0.0, 2 * np.pi, 2)
            out[idx] += rng.normal() * np.cos(kx * X + px) * np.cos(ky * Y + py)
    return out


def generic_point(problem: TransportProblem, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A generic Taylor-test point ``(phi0, u, direction)``, not chosen to avoid kinks.

    Returns
    -------
    phi0 : ndarray, shape (ny, nx)
        A mixture of 2-5 Gaussians with random centres, widths and weights, plus
        one per cent of the uniform density.
    u : ndarray, shape (K, 2, ny, nx)
        A random smooth field (a few random cosine modes per interval and
        component) that changes sign in space, scaled to at most 0.6 u_max per
        component and inside the speed disk.
    direction : ndarray, shape (K, 2, ny, nx)
        Another random smooth field plus white noise.

    Notes
    -----
    Unlike :func:`taylor_point`, nothing keeps the path away from upwind
    switches or limiter branches; :func:`~adjointdoc.verification.taylor_test`
    has to find the asymptotic regime below the nearest kink.
    """
    g = problem.grid
    phi = np.zeros(g.shape)
    for _ in range(int(rng.integers(2, 6))):
        m = rng.uniform([0.15 * g.Lx, 0.15 * g.Ly], [0.85 * g.Lx, 0.85 * g.Ly])
        phi += rng.uniform(0.2, 1.0) * g.gaussian((m[0], m[1]), rng.uniform(0.004, 0.02) * g.area)
    lead = (problem.n_intervals, 2)
    u = _smooth_field(g, rng, lead)
    u *= 0.6 * problem.speed_bound / np.max(np.abs(u))
    speed = np.hypot(u[:, 0], u[:, 1])
    u *= np.minimum(1.0, 0.9 * problem.speed_bound / np.maximum(speed, 1e-300))[:, None]
    d = _smooth_field(g, rng, lead) + 0.3 * rng.uniform(-1.0, 1.0, u.shape)
    # Gaussian cell averages are exactly zero where the tails underflow; two equal
    # neighbours put the point *on* a limiter kink, so add a one per cent floor
    phi = g.normalize(phi) + 0.01 / g.area
    return g.normalize(phi), u, d


#: every scheme x limiter x stepper of the transport solver
ALL_DISCRETIZATIONS = (
    Discretization("donor", stepper="euler"), Discretization("donor", stepper="ssprk2"),
    Discretization("muscl", "minmod", "euler"), Discretization("muscl", "minmod", "ssprk2"),
    Discretization("muscl", "vanleer", "euler"), Discretization("muscl", "vanleer", "ssprk2"),
)


def _disc_name(disc: Discretization) -> str:
    return disc.scheme + (f"/{disc.limiter}" if disc.scheme == "muscl" else "") + \
        f"/{disc.stepper}"


def generic_taylor_rows(points: int = 20, seed: int = 0,
                        discretizations=ALL_DISCRETIZATIONS) -> list[dict]:
    """Taylor tests at ``points`` generic random points per objective x discretisation.

    The objectives are the four transport objectives of :mod:`adjointdoc.objectives`
    and ``-P_t`` of the track-detection objective, under the distinct-sensor coverage
    (which depends on u directly) and the paper's piece sum. One row per pair; it passes
    when every point does (rate 2 in the asymptotic regime, kinks crossed by
    the larger steps allowed).
    """
    # a small problem: each face and limiter switch is a kink of J, and the fewer
    # there are, the farther the nearest one lies from a random point
    g = Grid(16, 14, 90.0, 82.51)
    X, Y = g.mesh()
    rng = np.random.default_rng(seed)
    objs = [TrackingTerm(g.gaussian((50, 30), 100.0)), ControlEffort(0.1),
            TerminalPotential(((X - 60) ** 2 + (Y - 40) ** 2) / 1000),
            TerminalTrackingTerm(g.uniform())]
    rows = []
    for disc in discretizations:
        p = TransportProblem(g, 1 / 6, 4, 6.0, discretization=disc)
        sc = Scenario.quick(nx=g.nx, ny=g.ny, horizon_hours=2 / 3, window_hours=2 / 3,
                            n_headings=4, n_speeds=1, scheme=disc.scheme, limiter=disc.limiter,
                            stepper=disc.stepper, control_effort=0.0)
        cases = [(obj.name, lambda phi0, obj=obj, p=p: ReducedFunctional(p, phi0, obj))
                 for obj in objs]
        cases.append(("-P_t", lambda phi0, sc=sc: doc_functional(sc, phi0=phi0)))
        paper = sc.replace(coverage_model="piece_sum")
        cases.append(("-P_t (piece sum)", lambda phi0, sc=paper: doc_functional(sc, phi0=phi0)))
        for name, make in cases:
            ok, kinks = 0, 0
            for _ in range(points):
                J = make(g.uniform())
                phi0, u, d = generic_point(J.problem, rng)
                r = taylor_test(make(phi0), u, d)
                ok += r.passed()
                kinks += r.diagnosis == "kink crossed"
            rows.append(_row(f"taylor {name} {_disc_name(disc)}: generic points passed "
                             f">= {points} (kinks crossed at {kinks})", ok, points, ok == points))
    return rows


def coast_mask(grid: Grid) -> np.ndarray:
    """A test coast: a strip along the west wall with a cape, and an island."""
    X, Y = grid.mesh()
    land = X < 0.15 * grid.Lx + 0.1 * grid.Lx * (Y > 0.6 * grid.Ly)
    land |= (X - 0.6 * grid.Lx) ** 2 + (Y - 0.4 * grid.Ly) ** 2 < (0.12 * grid.Lx) ** 2
    return land


def land_rows(points: int = 5, seed: int = 0) -> list[dict]:
    """With land: mass on water and an empty land, and Taylor tests of the transport
    objectives and of -P_t, for every scheme x limiter x stepper."""
    g = Grid(16, 14, 90.0, 82.51)
    land = coast_mask(g)
    rng = np.random.default_rng(seed)
    sc = Scenario.quick(nx=g.nx, ny=g.ny, horizon_hours=2 / 3, window_hours=2 / 3,
                        n_headings=4, n_speeds=1, control_effort=0.0)
    objs = [TrackingTerm(g.gaussian((50, 30), 100.0)), ControlEffort(0.1),
            TrackDetectionObjective(TargetModel.from_scenario(sc), land=land)]
    rows = []
    for disc in ALL_DISCRETIZATIONS:
        p = TransportProblem(g, 1 / 6, 4, 6.0, discretization=disc, land=land)
        mass, on_land, ok, kinks = 0.0, 0.0, 0, 0
        for _ in range(points):
            phi0, u, d = generic_point(p, rng)
            phi0 = g.normalize(np.where(land, 0.0, phi0))
            d[:, :, land] = 0.0
            phi = p.forward(phi0, u)
            mass = max(mass, float(np.max(np.abs(g.integrate(phi) - 1.0))))
            on_land = max(on_land, float(np.max(np.abs(phi[:, land]))))
            for obj in objs:
                r = taylor_test(ReducedFunctional(p, phi0, obj), u, d)
                ok += r.passed()
                kinks += r.diagnosis == "kink crossed"
        name = _disc_name(disc)
        rows.append(_row(f"land {name}: mass error on water <= 1e-13", mass, 1e-13,
                         mass <= 1e-13))
        rows.append(_row(f"land {name}: largest density on land == 0", on_land, 0.0,
                         on_land == 0.0))
        n = points * len(objs)
        rows.append(_row(f"land {name}: taylor generic points passed >= {n} (kinks crossed "
                         f"at {kinks})", ok, n, ok == n))
    return rows


def taylor_rows(size: BatterySize = BatterySize(), seed: int = 0) -> list[dict]:
    g = Grid(24, 20, 90.0, 82.51)
    X, Y = g.mesh()
    rng = np.random.default_rng(seed)
    discs = [Discretization("donor", stepper="euler"), Discretization("donor", stepper="ssprk2"),
             Discretization("muscl", "vanleer", "ssprk2"), Discretization("muscl", "minmod",
                                                                          "euler")]
    objs = [TrackingTerm(g.gaussian((50, 30), 100.0)), ControlEffort(0.1),
            TerminalPotential(((X - 60) ** 2 + (Y - 40) ** 2) / 1000),
            TerminalTrackingTerm(g.uniform())]
    rows = []
    for disc in discs[:size.taylor_discretizations]:
        p = TransportProblem(g, 1 / 6, 6, 6.0, discretization=disc)
        for obj in objs:
            phi0, u = taylor_point(p, rng, g.gaussian((40, 45), 150.0))
            J = ReducedFunctional(p, phi0, obj)
            r = taylor_test(J, u, h0=0.1, n=10, seed=seed)
            name = f"taylor rate {obj.name} {disc.scheme}"
            if disc.scheme == "muscl":
                name += f"/{disc.limiter}"
            name += f"/{disc.stepper} in [1.9, 2.1]"
            rows.append(_row(name, r.rate, 2.1, r.passed()))
    return rows


def contraction_problem(n: int, a: float = 0.2, T: float = 2.0, K: int = 8):
    """Contraction ``v = -a (x - c)`` with a smooth terminal cost on [0, 10]^2."""
    g = Grid(n, n, 10.0, 10.0)
    X, Y = g.mesh()
    c = np.array(g.centre)

    def gfun(x, y):
        return np.sin(0.5 * x) * np.cos(0.3 * y) + 0.05 * x * y

    p = TransportProblem(g, T / K, K, a * 5.0, discretization=Discretization("donor"))
    u = np.zeros(p.control_shape)
    u[:, 0] = -a * (X - c[0])
    u[:, 1] = -a * (Y - c[1])
    phi0 = g.gaussian((4.0, 6.0), 1.0)
    obj = TerminalPotential(gfun(X, Y))
    s0 = np.exp(-a * T)
    exact0 = gfun(c[0] + s0 * (X - c[0]), c[1] + s0 * (Y - c[1]))
    seed0 = gfun(X, Y) * np.exp(-2 * a * T)
    inner = (np.abs(X - c[0]) < 3) & (np.abs(Y - c[1]) < 3)
    return p, u, phi0, obj, exact0, seed0, inner


def costate_rows(size: BatterySize = BatterySize()) -> list[dict]:
    rows = []
    ns = size.costate_grids
    errs_d, errs_c, gdiff = [], [], []
    for n in ns:
        p, u, phi0, obj, exact0, seed0, inner = contraction_problem(n)
        J = ReducedFunctional(p, phi0, obj)
        lam_d = J.costate(u)
        phi = J.state(u)
        _, dphi, _ = obj.value_and_derivative(phi, u, p)
        lam_c = continuous_costate(p, u, dphi)
        lam_s = continuous_costate(p, u, dphi, form="seed")
        errs_d.append(np.max(np.abs(lam_d[0] - exact0)[inner]))
        errs_c.append(np.max(np.abs(lam_c[0] - exact0)[inner]))
        seed_err = np.max(np.abs(lam_s[0] - exact0)[inner])
        seed_own = np.max(np.abs(lam_s[0] - seed0)[inner])
        gd, gc = J.gradient(u), continuous_gradient(p, phi0, u, obj)
        gdiff.append(np.linalg.norm(gd - gc) / np.linalg.norm(gd))
        K = p.n_intervals
        duality = [float(np.sum(lam_d[k] * phi[k])) for k in range(K + 1)]
    h = 10.0 / np.array(ns)
    rows.append(_row(f"contraction: discrete costate error vs g(e^(-a(T-t))x), n={ns[-1]}",
                     errs_d[-1], 0.05, errs_d[-1] < 0.05))
    rows.append(_row(f"contraction: continuous costate error, n={ns[-1]}", errs_c[-1], 0.05,
                     errs_c[-1] < 0.05))
    rows.append(_row("contraction: discrete costate order >= 0.8", fit_order(h, errs_d), 0.8,
                     fit_order(h, errs_d) >= 0.8))
    rows.append(_row("contraction: seed form (16) misses the solution (error >= 0.5)",
                     seed_err, 0.5, seed_err >= 0.5))
    rows.append(_row("contraction: seed form matches g(x) e^(-2a(T-t)) instead", seed_own, 0.05,
                     seed_own < 0.05))
    o = fit_order(h, gdiff)
    rows.append(_row("continuous -> discrete gradient, fitted order >= 0.5", o, 0.5, o >= 0.5))
    spread = (max(duality) - min(duality)) / abs(duality[0])
    rows.append(_row("duality: sum lam_k phi_k constant (donor, no running cost)", spread,
                     1e-12, spread <= 1e-12))
    return rows


def lq_problem(n: int, scheme: str = "muscl", beta: float = 1.0, T: float = 1.0,
               umax: float = 8.0):
    """Closed-form linear-quadratic problem: returns (J, u_exact, J_star).

    f = u, L = phi |u|^2 / 2, Phi = int phi_T beta |x - x*|^2 / 2, Gaussian phi0 on
    [0, 10]^2. The optimum is ``u = -p(t)(x - x*)``, ``p = beta / (1 + beta (T - t))``
    and ``J* = beta (|m0 - x*|^2 + tr Sigma0) / (2 (1 + beta T))``. The interval is
    chosen so that one substep fits in it (the effort quadrature is then exact in time).
    """
    g = Grid(n, n, 10.0, 10.0)
    X, Y = g.mesh()
    xs, m0, s2 = np.array([6.0, 6.0]), np.array([3.0, 3.0]), 0.49
    disc = Discretization(scheme, "vanleer", "ssprk2")
    K = math.ceil(T * umax * (1 / g.dx + 1 / g.dy) / (disc.cfl * disc.limit))
    p = TransportProblem(g, T / K, K, umax, discretization=disc)
    obj = ControlEffort(1.0) + TerminalPotential(0.5 * beta * ((X - xs[0]) ** 2
                                                               + (Y - xs[1]) ** 2))
    J = ReducedFunctional(p, g.gaussian(m0, s2), obj)
    tk = p.times[:-1] + 0.5 * p.interval
    pt = beta / (1 + beta * (T - tk))
    u_exact = np.clip(-pt[:, None, None, None] * np.stack([X - xs[0], Y - xs[1]])[None],
                      -umax, umax)
    J_star = beta * (np.sum((m0 - xs) ** 2) + 2 * s2) / (2 * (1 + beta * T))
    return J, u_exact, J_star


def lq_rows(size: BatterySize = BatterySize()) -> list[dict]:
    rows = []
    for n in size.lq_grids:
        J, u_exact, J_star = lq_problem(n)
        res = projected_lbfgs(J, u_exact * 0.0, maxiter=size.lq_maxiter, rtol=1e-6)
        err = abs(res.J - J_star) / J_star
        rows.append(_row(f"LQ closed form: |J - J*|/J*, n={n}", err, 0.05, err <= 0.05))
    return rows


def run_battery(quick: bool = False, size: BatterySize | None = None) -> list[dict]:
    """Run the checks; ``quick`` (:meth:`BatterySize.quick`) skips the slower ones.

    ``size`` overrides ``quick``.
    """
    size = size or (BatterySize.quick() if quick else BatterySize.full())
    rows = []
    for name, err in dot_test().items():
        rows.append(_row(f"dot test {name}", err, 1e-12, err <= 1e-12))
    rows += taylor_rows(size)
    rows += generic_taylor_rows(points=size.generic_points)
    rows += land_rows(points=max(2, size.generic_points // 4))
    rows += costate_rows(size)
    rows += _detection_rows()
    rows += lq_rows(size)
    return rows


def _detection_rows() -> list[dict]:
    rows = []
    rng = np.random.default_rng(3)
    for scheme in SCHEMES:
        sc = Scenario.quick(nx=32, ny=30, horizon_hours=4.0, window_hours=1.0, scheme=scheme)
        J = doc_functional(sc, eps=1e-4)
        phi0, u = taylor_point(J.problem, rng, J.phi0)
        J = doc_functional(sc, eps=1e-4, phi0=phi0)
        r = taylor_test(J, u, h0=0.5, n=8)
        rows.append(_row(f"taylor rate -P_t + effort through {scheme} transport in [1.9, 2.1]",
                         r.rate, 2.1, r.passed()))
    return rows
