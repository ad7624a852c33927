"""Tests of the track-detection probability P_t and its derivative."""

from __future__ import annotations

import json

import numpy as np
import pytest

from adjointdoc._kernels import detection as kd
from adjointdoc.detection import (
    TargetModel,
    TrackDetectionObjective,
    coverage,
    detection_function,
    direct_coverage,
    evaluate_dataset,
    probability,
    probability_and_derivative,
    subcell_points,
    transforms,
)
from adjointdoc.detection.kernels import piece_kernels
from adjointdoc.errors import ConfigError, ShapeError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.scenario import Scenario
from adjointdoc.verification import taylor_test


# ------------------------------------------------------------------ fixtures
def small_scenario(**kw) -> Scenario:
    """3 intervals of 30 min, 1 h windows starting every interval (2 windows).

    The paper's piece sum: this file tests its sweep (the distinct-sensor model
    has its own file, test_distinct.py).
    """
    base = dict(
        coverage_model="piece_sum",
        Lx=30.0,
        Ly=27.0,
        nx=30,
        ny=27,
        horizon_hours=1.5,
        interval_minutes=30.0,
        window_hours=1.0,
        window_stride_intervals=1,
        sensor_range_km=3.0,
        speed_min_kmh=4.0,
        speed_max_kmh=8.0,
        n_headings=4,
        n_speeds=2,
        kernel_supersample=3,
        n_agents=20,
        gamma=3,
        heading_kappa=1.0,
    )
    base.update(kw)
    return Scenario(**base)


@pytest.fixture(scope="module")
def small():
    sc = small_scenario()
    return sc, TargetModel.from_scenario(sc), sc.grid


def moving_blob(grid: Grid, K: int) -> np.ndarray:
    """A Gaussian that drifts 4 km east per interval, shape (K, ny, nx)."""
    return np.stack([grid.gaussian((9.0 + 4.0 * k, 13.0), 25.0) for k in range(K)])


# ------------------------------------------------------------ stadium check
def _stadium_errors(nx: int) -> np.ndarray:
    L = 160.0
    sc = Scenario(
        Lx=L,
        Ly=L,
        nx=nx,
        ny=nx,
        horizon_hours=1.0,
        window_hours=1.0,
        n_headings=8,
        n_speeds=2,
        speed_min_kmh=8.0,
        speed_max_kmh=16.0,
        kernel_supersample=6,
    )
    model = TargetModel.from_scenario(sc)
    grid = sc.grid
    c = coverage(grid.uniform(), model, grid)
    r, tau = sc.sensor_range_km, sc.window_hours
    # a central start: every track of at most 16 km + r stays far from the walls
    centre = c[0, :, :, nx // 2, nx // 2]
    exact = sc.n_agents * (2 * r * model.speed * tau + np.pi * r * r) / grid.area
    return sc.n_agents * centre / exact[None, :] - 1.0


def test_static_uniform_coverage_is_the_stadium_area():
    coarse = _stadium_errors(80)  # dx = 2 km = r / 2
    fine = _stadium_errors(160)  # dx = 1 km
    assert np.max(np.abs(coarse)) < 0.02
    assert np.max(np.abs(fine)) < 0.006
    assert np.mean(np.abs(fine)) < 0.6 * np.mean(np.abs(coarse))


def test_pieces_add_up_to_the_stadium(small):
    sc, model, grid = small
    for j in range(model.heading.size):
        K, _ = piece_kernels(model, grid, j, 1)
        # disjoint pieces: each cell fraction is a probability, and the total is one stadium
        assert K.shape[0] == sc.window_intervals
        assert np.all(K >= 0) and np.all(K.sum(axis=0) <= 1 + 1e-12)
        V = model.speed[1]
        area = 2 * sc.sensor_range_km * V * sc.window_hours + np.pi * sc.sensor_range_km**2
        assert abs(K.sum() * grid.cell_area / area - 1) < 0.03


def test_subcell_pattern_is_point_symmetric():
    for S in (1, 2, 3, 6):
        u, v = subcell_points(S)
        a = set(zip(np.round(u, 12), np.round(v, 12), strict=True))
        b = set(zip(np.round(-u, 12), np.round(-v, 12), strict=True))
        assert a == b and len(a) == S * S
        assert np.all(np.abs(u) < 0.5) and np.all(np.abs(v) < 0.5)


# ------------------------------------------------------- direct-summation twin
def test_fft_coverage_equals_direct_summation():
    sc = small_scenario(nx=13, ny=11, Lx=20.0, Ly=17.0, n_headings=6)
    model, grid = TargetModel.from_scenario(sc), sc.grid
    rng = np.random.default_rng(1)
    phi = rng.random((model.n_intervals, *grid.shape))
    a = coverage(phi, model, grid)
    b = direct_coverage(phi, model, grid)
    assert a.shape == (model.n_windows, 6, 2, 11, 13)
    assert np.max(np.abs(a - b)) <= 1e-12 * np.max(np.abs(b))
    # a static density is the constant series
    s = coverage(phi[0], model, grid)
    c = coverage(np.broadcast_to(phi[0], phi.shape), model, grid)
    assert np.max(np.abs(s - c)) <= 1e-13 * np.max(np.abs(c))


def test_probability_paths_agree(small):
    _, model, grid = small
    phi = moving_blob(grid, model.n_intervals)
    for form in ("poisson", "binomial"):
        c = direct_coverage(phi, model, grid)
        F, _ = detection_function(c, model.n_agents, model.gamma, form)
        w = (
            model.window_weights[:, None, None]
            * model.heading_weights[:, :, None]
            * model.speed_weight[None, None, :]
        )
        ref = float(np.einsum("sjv,sjvyx->", w, F)) / grid.nx / grid.ny
        P1 = probability(phi, model, grid, form=form)
        P2, _, _ = probability_and_derivative(phi, model, grid, form=form)
        assert abs(P1 - ref) < 1e-13 and abs(P2 - ref) < 1e-13


# --------------------------------------------------------------- Monte Carlo
def _in_piece(d, theta, V, r, dt, M):
    """Piece index (0..M-1) of relative positions d (..., 2), or -1 outside the stadium."""
    e = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    a = np.sum(d * e, axis=-1)
    b = d[..., 1] * e[..., 0] - d[..., 0] * e[..., 1]
    L = V * dt * M
    inside = (a - np.clip(a, 0, L)) ** 2 + b**2 <= r * r
    piece = np.clip(np.floor(a / (V * dt)), 0, M - 1).astype(int)
    return np.where(inside, piece, -1)


def _draw_targets(model, grid, n, rng):
    s = rng.integers(0, model.n_windows, n)
    cdf = np.cumsum(model.heading_weights, axis=1)
    j = np.minimum((cdf[s] < rng.random(n)[:, None]).sum(1), model.heading.size - 1)
    v = rng.choice(model.speed.size, size=n, p=model.speed_weight)
    cell = rng.integers(0, grid.nx * grid.ny, n)
    x0 = np.stack([grid.x[cell % grid.nx], grid.y[cell // grid.nx]], axis=1)
    return s, model.heading[j], model.speed[v], x0


def _draw_sensors(phi, grid, S, shape, rng):
    """Sensor positions (shape + (2,)): a cell with probability phi dA, then a sub-point."""
    p = (phi * grid.cell_area).ravel()
    cell = rng.choice(p.size, size=shape, p=p / p.sum())
    u, v = subcell_points(S)
    k = rng.integers(0, u.size, size=shape)
    return np.stack(
        [grid.x[cell % grid.nx] + u[k] * grid.dx, grid.y[cell // grid.nx] + v[k] * grid.dy],
        axis=-1,
    )


def _mc(model, grid, phi_k, n, rng, form):
    """Monte Carlo estimate (mean, standard error) of exactly the modelled P_t.

    Targets are drawn from the quadrature law (window, heading node, speed node,
    start cell centre). Sensors sit at one of the cell's kernel sub-points, the
    discrete geometry the model integrates, so a sensor in cell x lies in piece
    m with probability K_m(x - x0).

    * binomial, static phi: N sensors iid from phi; a sensor detects when it
      lies in the stadium (pieces are disjoint, so P(detect) = c exactly) and
      the count of detecting sensors is Bin(N, c).
    * poisson, any phi_k: in each interval s+m of the window a fresh Poisson(N)
      number of sensors is drawn iid from phi_{s+m}; those in piece m detect.
      The hit counts are independent Poisson(N c_m), so the total is
      Poisson(N c) and each hit is a distinct sensor draw.
    """
    s, theta, V, x0 = _draw_targets(model, grid, n, rng)
    dt, M, S = model.interval_hours, model.window_intervals, model.kernel_supersample
    r, N = model.sensor_range_km, model.n_agents
    starts = model.window_index[s]
    hits = np.zeros(n, dtype=int)
    if form == "binomial":
        pos = _draw_sensors(phi_k[0], grid, S, (n, N), rng)
        piece = _in_piece(pos - x0[:, None], theta[:, None], V[:, None], r, dt, M)
        hits = (piece >= 0).sum(axis=1)
    else:
        nmax = N + 8 * int(np.sqrt(N)) + 8
        for m in range(M):
            count = rng.poisson(N, n)
            assert count.max() < nmax
            pos = np.empty((n, nmax, 2))
            for k in np.unique(starts + m):
                sel = starts + m == k
                pos[sel] = _draw_sensors(phi_k[k], grid, S, (sel.sum(), nmax), rng)
            piece = _in_piece(pos - x0[:, None], theta[:, None], V[:, None], r, dt, M)
            live = np.arange(nmax)[None, :] < count[:, None]
            hits += ((piece == m) & live).sum(axis=1)
    det = hits >= model.gamma
    p = det.mean()
    return p, np.sqrt(p * (1 - p) / n)


@pytest.mark.parametrize(
    "case, form",
    [("static", "binomial"), ("static", "poisson"), ("moving", "poisson")],
)
def test_probability_matches_monte_carlo(small, case, form):
    _, model, grid = small
    K = model.n_intervals
    if case == "static":
        phi = grid.normalize(grid.gaussian((12.0, 15.0), 30.0) + 0.5 * grid.uniform())
        phi_k = np.broadcast_to(phi, (K, *grid.shape))
    else:
        phi_k = moving_blob(grid, K)
    P = probability(phi_k, model, grid, form=form)
    p_mc, se = _mc(model, grid, phi_k, 30000, np.random.default_rng(7), form)
    assert 0.1 < P < 0.9  # a test with power
    assert abs(P - p_mc) < 3 * se, (P, p_mc, se)


# ---------------------------------------------------------------- derivative
@pytest.mark.parametrize("form", ["poisson", "binomial"])
def test_taylor_remainder_is_second_order(small, form):
    _, model, grid = small
    rng = np.random.default_rng(3)
    phi = moving_blob(grid, model.n_intervals) + 0.3 / grid.area
    d = (rng.random(phi.shape) - 0.5) * phi

    def J(p):
        return -probability(p, model, grid, form=form)

    P, dP, _ = probability_and_derivative(phi, model, grid, form=form)
    res = taylor_test(J, phi, d, h0=0.5, n=5, derivative=lambda p: -dP)
    assert res.passed(), res.summary()
    assert 2.1 > res.rate > 1.9, res.summary()
    assert min(res.remainders) > 1e-12  # well above round-off, so the rate is meaningful


@pytest.mark.parametrize("form", ["poisson", "binomial"])
@pytest.mark.parametrize("stride", [1, 2])  # overlapping windows / windows tiling 4 intervals
def test_static_path_equals_the_full_path(form, stride):
    """A 2-D density takes the one-window path; it must equal the constant series."""
    sc = small_scenario(horizon_hours=2.0, window_stride_intervals=stride)
    model, grid = TargetModel.from_scenario(sc), sc.grid
    assert model.n_windows == (3 if stride == 1 else 2)
    phi = grid.normalize(grid.gaussian((15.0, 12.0), 40.0) + 0.2 * grid.uniform())
    P1, d1, _ = probability_and_derivative(phi, model, grid, form=form)
    full = np.broadcast_to(phi, (model.n_intervals, *grid.shape))
    P2, d2, _ = probability_and_derivative(full, model, grid, form=form)
    assert d1.shape == grid.shape and d2.shape == full.shape
    assert 0.05 < P2 < 0.95 and abs(P1 - P2) < 1e-15
    assert probability(phi, model, grid, form=form) == pytest.approx(P2, rel=1e-15, abs=0)
    # the static derivative is the sum over intervals
    np.testing.assert_allclose(d1, d2.sum(axis=0), rtol=1e-12, atol=1e-15 * np.abs(d1).max())


@pytest.mark.parametrize("form", ["poisson", "binomial"])
def test_detection_function_derivative(form):
    c = np.linspace(1e-4, 0.3, 200)
    F, dF = detection_function(c, 20, 3, form)
    h = 1e-5 * c  # relative step: F ~ c^gamma near zero
    Fp, _ = detection_function(c + h, 20, 3, form)
    Fm, _ = detection_function(c - h, 20, 3, form)
    np.testing.assert_allclose(dF, (Fp - Fm) / (2 * h), rtol=1e-6, atol=1e-9)
    assert np.all(np.diff(F) > 0) and np.all((F >= 0) & (F <= 1))


def test_objective_places_minus_derivative(small):
    _, model, grid = small
    K = model.n_intervals

    class Problem:
        pass

    pb = Problem()
    pb.grid, pb.interval, pb.n_intervals = grid, model.interval_hours, K
    pb.times = np.arange(K + 1) * model.interval_hours
    phi = np.concatenate([moving_blob(grid, K), grid.uniform()[None]])
    u = np.zeros((K, 2, *grid.shape))
    obj = TrackDetectionObjective(model)
    J, gphi, gu = obj.value_and_derivative(phi, u, pb)
    P, dP, _ = probability_and_derivative(phi[:K], model, grid)
    assert J == pytest.approx(-P, abs=1e-14) and obj.value(phi, u, pb) == pytest.approx(J)
    assert gu is None and np.all(gphi[K] == 0)
    np.testing.assert_allclose(gphi[:K], -dP, rtol=1e-12, atol=1e-16)
    single = TrackDetectionObjective(model, precision="single")
    Js, gs, _ = single.value_and_derivative(phi, u, pb)
    assert single.describe()["precision"] == "single"
    assert abs(Js - J) < 1e-6 * abs(J) and np.max(np.abs(gs - gphi)) < 1e-6 * np.max(np.abs(gphi))
    pb.n_intervals = K + 1
    with pytest.raises(ValidationError, match="target model expects 3"):
        obj.value(np.concatenate([phi, phi[:1]]), u, pb)


def test_frequency_kernels_are_transposes():
    """<correlate(Phi), G> = <Phi, convolve(G)> in the complex inner product."""
    rng = np.random.default_rng(4)
    K, J, V, M, F = 7, 2, 3, 3, 1100  # F spans two frequency blocks
    starts = np.array([0, 2, 4])

    def crandn(*shape):
        return rng.standard_normal(shape) + 1j * rng.standard_normal(shape)

    Phi, G, Ks = crandn(K, F), crandn(J, 2, V, starts.size, F), crandn(J, V, M, F)
    kr, ki = Ks.real.copy(), Ks.imag.copy()
    for correlate, convolve in ((kd.correlate, kd.convolve),
                                (kd.correlate_parallel, kd.convolve_parallel)):
        out = np.empty(G.shape, dtype=complex)
        correlate(Phi.real.copy(), Phi.imag.copy(), kr, ki, starts, out)
        # heading j against conj(K), its opposite against K (direct reference)
        win = np.stack([Phi[s : s + M] for s in starts])  # (W, M, F)
        ref = np.einsum("wmf,jvmf->jvwf", win, Ks.conj())
        np.testing.assert_allclose(out[:, 0], ref, rtol=1e-12, atol=1e-12)
        grad = np.zeros((K, F), dtype=complex)
        convolve(G, kr, ki, starts, grad)
        lhs = np.vdot(G, out)  # sum conj(G) out
        rhs = np.vdot(grad, Phi)
        assert abs(lhs - rhs) < 1e-12 * abs(lhs)


def test_compiled_exp_is_within_one_ulp_of_libm():
    """exp(-lam) of the Poisson kernel against NumPy's (libm) exp, normal and subnormal range."""
    from numba import njit

    from adjointdoc._kernels.exp import exp_neg

    @njit(fastmath=True)  # a fastmath caller, as the kernel is: the reduction must stay exact
    def run(lam, out):
        for i in range(lam.size):
            out[i] = exp_neg(lam[i])

    rng = np.random.default_rng(3)
    lam = np.concatenate([[0.0, 5e-324, 1e-300, 1e-17, 0.5 * np.log(2), np.log(2)],
                          np.geomspace(1e-16, 760.0, 20001), rng.uniform(0, 760, 200000),
                          np.arange(1, 1100) * np.log(2)])  # k ln 2: the reduction's seams
    out = np.empty_like(lam)
    run(lam, out)
    ref = np.exp(-lam)
    normal = ref >= np.finfo(float).tiny
    assert out[0] == 1.0 and np.all(out[normal] <= 1.0)
    ulps = np.abs(out[normal] - ref[normal]) / np.spacing(ref[normal])
    assert ulps.max() <= 1.0, ulps.max()
    # below the normal range one subnormal step, and 0 where libm gives 0
    assert np.max(np.abs(out[~normal] - ref[~normal])) <= 5e-324
    assert np.all(out[ref == 0.0] == 0.0) and np.any(ref == 0.0)
    edge = np.array([np.inf, np.nan, 1e300])
    res = np.empty(3)
    run(edge, res)
    assert res[0] == 0.0 and np.isnan(res[1]) and res[2] == 0.0


@pytest.mark.parametrize("gamma", [1, 2, 3, 5])
def test_poisson_kernel_matches_the_incomplete_gamma(gamma):
    """Both branches of the compiled Poisson terms (tail series below 1/4) and the clip at 0."""
    from scipy import special

    lam = np.concatenate([[-1e-17, 0.0], np.geomspace(1e-6, 20.0, 199)])
    coef, weight = 2.5, np.array([0.3])
    lp = np.maximum(lam, 0.0)
    F = special.gammainc(gamma, lp)
    dF = np.exp(special.xlogy(gamma - 1, lp) - lp - special.gammaln(gamma))

    def run(lam_row):
        corr = np.concatenate([lam_row / coef, [7.0, 7.0, 7.0]])[None, None]  # 3 pad columns
        P = kd.poisson_terms(corr, lam_row.size, coef, gamma, weight)
        return P, corr[0, 0]

    P, g = run(lam)
    assert P == pytest.approx(weight[0] * F.sum(), rel=1e-14)
    np.testing.assert_allclose(g[:-3], weight[0] * coef * dF, rtol=1e-13, atol=0)
    assert np.all(g[-3:] == 0.0)  # the padding is cleared for the forward transform
    # each term to relative accuracy, the smallest ones (tail branch) included; F(0) = 0
    for i in (2, 3, 50, 120, 145, 150, 190):
        one = np.zeros_like(lam)
        one[i] = lam[i]
        assert run(one)[0] == pytest.approx(weight[0] * F[i], rel=1e-13)


@pytest.mark.parametrize("static", [False, True])
def test_single_precision_error_is_below_1e6(small, static):
    _, model, grid = small
    phi = moving_blob(grid, model.n_intervals) + 0.3 / grid.area
    phi = phi[0] if static else phi
    P, d, _ = probability_and_derivative(phi, model, grid)
    Ps, ds, _ = probability_and_derivative(phi, model, grid, precision="single")
    assert abs(Ps - P) < 1e-6 * P
    assert np.max(np.abs(ds - d)) < 1e-6 * np.max(np.abs(d))
    assert probability(phi, model, grid, precision="single") == Ps
    # float32 is really used: the error is well above double round-off
    assert abs(Ps - P) > 1e-12 * P or np.max(np.abs(ds - d)) > 1e-12 * np.max(np.abs(d))
    c = coverage(phi, model, grid, precision="single")
    c64 = coverage(phi, model, grid)
    assert np.max(np.abs(c - c64)) < 1e-6 * np.max(c64)


def test_parallel_loops_agree(small):
    _, model, grid = small
    phi = moving_blob(grid, model.n_intervals)
    P1, d1, _ = probability_and_derivative(phi, model, grid, workers=1)
    P2, d2, _ = probability_and_derivative(phi, model, grid, workers=2)
    assert abs(P1 - P2) < 1e-15
    np.testing.assert_allclose(d1, d2, rtol=1e-13, atol=1e-16)


def test_default_workers_are_numbas_threads(small, monkeypatch):
    """workers=None runs the sweep on the threads Numba runs: the same P_t to round-off."""
    import numba

    _, model, grid = small
    phi = moving_blob(grid, model.n_intervals)
    calls = []
    threaded = kd.correlate_parallel

    def spy(*args):
        calls.append(numba.get_num_threads())
        return threaded(*args)

    monkeypatch.setattr(kd, "correlate_parallel", spy)
    before = numba.get_num_threads()
    probability(phi, model, grid, workers=1)
    assert calls == []  # one worker: the one-thread loops
    probability(phi, model, grid)
    if before > 1:  # the threaded loops, on all of Numba's threads
        assert calls and set(calls) == {before}
    else:
        assert calls == []
    calls.clear()
    try:
        numba.set_num_threads(1)  # the default follows Numba's thread count
        probability(phi, model, grid)
        assert calls == []
    finally:
        numba.set_num_threads(before)
    P1 = probability(phi, model, grid, workers=1)
    assert abs(probability(phi, model, grid) - P1) < 1e-15 * P1
    for bad in (0, -2, 1.5, True, "2"):
        with pytest.raises(ConfigError, match=r"integer >= 1, or None"):
            probability(phi, model, grid, workers=bad)
    with pytest.raises(ConfigError, match=r"integer >= 1, or None"):
        TrackDetectionObjective(model, workers=0)


# ---------------------------------------------------------- Poisson vs binomial
def test_binomial_approaches_poisson_as_n_grows():
    lam = np.linspace(0.05, 8.0, 400)
    gaps = []
    for N in (10, 40, 160, 640):
        Fp, _ = detection_function(lam / N, N, 3, "poisson")
        Fb, _ = detection_function(lam / N, N, 3, "binomial")
        gaps.append(np.max(np.abs(Fp - Fb)))
    gaps = np.array(gaps)
    assert np.all(np.diff(gaps) < 0)
    # the gap is O(1/N): quadrupling N cuts it about four-fold
    assert np.all(gaps[1:] / gaps[:-1] < 0.35)
    assert gaps[-1] < 0.005


def test_poisson_and_binomial_close_on_the_model(small):
    _, model, grid = small
    phi = grid.uniform()
    Pp = probability(phi, model, grid, form="poisson")
    Pb = probability(phi, model, grid, form="binomial")
    # N = 20 >> gamma = 3 with c << 1: the forms differ by well under a tenth
    assert 0 < abs(Pp - Pb) < 0.1 * Pp


# ------------------------------------------------------------ target model
def test_heading_pdf_is_normalised_and_drifts():
    sc = Scenario.quick(window_hours=1.0)
    model = TargetModel.from_scenario(sc)
    dth = 2 * np.pi / model.heading.size
    assert model.n_windows == sc.n_intervals // sc.window_intervals
    np.testing.assert_allclose(model.heading_pdf.sum(axis=1) * dth, 1.0, rtol=1e-12)
    assert np.max(np.abs(np.diff(model.heading_pdf, axis=0))) > 1e-3
    np.testing.assert_allclose(model.speed_weight.sum(), 1.0)
    assert np.all((model.speed > sc.speed_min_kmh) & (model.speed < sc.speed_max_kmh))
    # seeded: the same scenario draws the same model
    again = TargetModel.from_scenario(sc)
    np.testing.assert_array_equal(model.heading_pdf, again.heading_pdf)


def test_sample_follows_the_model(small):
    sc, model, grid = small
    rng = np.random.default_rng(5)
    n = 40000
    smp = model.sample(n, rng, region=grid)
    assert smp["x0"].shape == (n, 2) and smp["theta"].shape == (n,)
    assert np.all((smp["x0"] >= 0) & (smp["x0"] <= [grid.Lx, grid.Ly]))
    assert np.all((smp["speed"] >= sc.speed_min_kmh) & (smp["speed"] <= sc.speed_max_kmh))
    assert set(np.unique(smp["t_start"])) <= set(model.window_start)
    # node-cell frequencies match the heading weights (averaged over windows)
    dth = 2 * np.pi / model.heading.size
    node = np.round(smp["theta"] / dth).astype(int) % model.heading.size
    freq = np.bincount(node, minlength=model.heading.size) / n
    want = model.heading_weights.mean(axis=0)
    assert np.max(np.abs(freq - want)) < 4 * np.sqrt(0.25 / n)
    with pytest.raises(ValidationError, match="needs region"):
        model.sample(3, rng)


def test_dataset_round_trip_and_cli(small, tmp_path, capsys):
    import xarray as xr

    _, model, grid = small
    K = model.n_intervals
    phi = np.concatenate([moving_blob(grid, K), grid.uniform()[None]])
    ds = model.to_dataset().assign(
        density=xr.Variable(("time", "y", "x"), phi),
    )
    ds = ds.assign_coords(time=np.arange(K + 1) * model.interval_hours, **grid.coords())
    for name in ("n_agents", "sensor_range_km", "gamma", "window_hours"):
        assert name in ds.attrs
    assert ds["heading_pdf"].dims == ("window_start", "heading")
    path = tmp_path / "solution.nc"
    ds.to_netcdf(path, engine="netcdf4")
    with xr.open_dataset(path, engine="netcdf4") as back:
        res = evaluate_dataset(back.load())
    assert res["P_t"] == pytest.approx(probability(phi[:K], model, grid), rel=1e-12)
    assert res["coverage_model"] == "piece_sum" and "P_t_distinct_poisson" not in res
    assert res["P_t_piece_sum_binomial"] == pytest.approx(
        probability(phi[:K], model, grid, form="binomial"), rel=1e-12
    )
    # the command line reads the same file and prints the same number
    from adjointdoc.cli import main

    assert main(["evaluate", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["P_t"] == pytest.approx(res["P_t"], rel=1e-12)
    with pytest.raises(ConfigError, match="lacks the target model"):
        evaluate_dataset(ds.drop_vars("heading_pdf"))
    with pytest.raises(ShapeError, match="time levels"):
        evaluate_dataset(ds.isel(time=slice(0, 2)))


# --------------------------------------------------------------- validation
def test_validation_errors(small):
    _, model, grid = small
    with pytest.raises(ShapeError, match=r"expected \(3, 27, 30\)"):
        probability(np.ones((2, 27, 30)), model, grid)
    with pytest.raises(ConfigError, match=r"unknown detection form 'gaussian': allowed values"):
        probability(grid.uniform(), model, grid, form="gaussian")
    with pytest.raises(ConfigError, match=r"unknown precision 'half': allowed values are "
                                          r"\['double', 'single'\].*exact to round-off"):
        probability(grid.uniform(), model, grid, precision="half")
    with pytest.raises(ConfigError, match="allowed values are"):
        detection_function(np.ones(2), 5, 2, "gauss")
    with pytest.raises(ConfigError, match="unknown detection form 'bin': allowed values"):
        TrackDetectionObjective(model, form="bin")
    kw = {k: getattr(model, k) for k in model.__dataclass_fields__}
    with pytest.raises(ValidationError, match="gamma=30 must lie in"):
        TargetModel(**{**kw, "gamma": 30})
    with pytest.raises(ValidationError, match="sensor_range_km=-1"):
        TargetModel(**{**kw, "sensor_range_km": -1.0})
    with pytest.raises(ValidationError, match="longer than the horizon"):
        TargetModel(**{**kw, "window_hours": 2.0})
    with pytest.raises(ValidationError, match="must be even"):
        TargetModel(**{**kw, "heading": np.arange(3) * 2 * np.pi / 3})
    with pytest.raises(ShapeError, match="heading_pdf has shape"):
        TargetModel(**{**kw, "heading_pdf": model.heading_pdf[:1]})
    with pytest.raises(ValidationError, match="speed_weight must sum to one"):
        TargetModel(**{**kw, "speed_weight": 2 * model.speed_weight})


def test_taylor_through_transport_with_respect_to_u(small):
    """J(u) = -P_t(phi(u)) with phi from the donor-cell transport solve."""
    from adjointdoc.adjoint import ReducedFunctional
    from adjointdoc.transport import Discretization, TransportProblem

    sc, model, grid = small
    K = model.n_intervals
    problem = TransportProblem(
        grid=grid,
        interval=model.interval_hours,
        n_intervals=K,
        speed_bound=sc.u_max_kmh,
        discretization=Discretization(scheme="donor", stepper="euler", parallel=False),
    )
    rf = ReducedFunctional(
        problem, grid.gaussian((10.0, 12.0), 20.0), TrackDetectionObjective(model)
    )
    rng = np.random.default_rng(11)
    # a control of fixed sign keeps the upwind switches still, so J is smooth in u
    u = np.empty((K, 2, *grid.shape))
    u[:, 0] = 3.0 + 0.5 * rng.random((K, *grid.shape))
    u[:, 1] = -2.0 + 0.5 * rng.random((K, *grid.shape))
    d = rng.random(u.shape) - 0.5
    res = taylor_test(rf, u, d, h0=0.5, n=5)
    assert res.passed(), res.summary()
    assert 2.1 > res.rate > 1.9, res.summary()


def test_kernel_planes_are_built_per_arithmetic(small):
    """Each (static, precision) set of planes is built on its own, with the same numbers.

    A single-precision sweep never holds the double-precision spectra: making
    the object and its float32 planes peaks below the size of the double planes.
    """
    import tracemalloc

    from adjointdoc.detection.kernels import KernelSpectra

    sc = small_scenario(n_headings=16, n_speeds=3)
    model, grid = TargetModel.from_scenario(sc), sc.grid
    tracemalloc.start()
    try:
        fresh = KernelSpectra(model, grid)
        re32, im32 = fresh.planes(False, "single")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    built = KernelSpectra(model, grid)
    re, im = built.planes(False, "double")
    assert (re.shape[0], re.shape[1], re.shape[2]) == (8, 3, model.window_intervals)
    assert peak < re.nbytes + im.nbytes
    assert re32.dtype == np.float32
    np.testing.assert_array_equal(re32, re.astype(np.float32))
    np.testing.assert_array_equal(im32, im.astype(np.float32))
    # the whole stadium is the sum of its pieces, summed in double before rounding
    rs, is_ = fresh.planes(True, "single")
    np.testing.assert_array_equal(rs, re.sum(axis=2, keepdims=True).astype(np.float32))
    np.testing.assert_array_equal(is_, im.sum(axis=2, keepdims=True).astype(np.float32))
    assert fresh.planes(False, "single")[0] is re32  # cached
    # derived from the double pieces once they exist: the same arrays as from the kernels
    for static in (False, True):
        d_re, d_im = built.planes(static, "single")
        k_re, k_im = fresh.planes(static, "single")
        assert np.array_equal(d_re, k_re) and np.array_equal(d_im, k_im)
    from_kernels = KernelSpectra(model, grid).planes(True, "double")  # no double pieces yet
    for a, b in zip(from_kernels, built.planes(True, "double"), strict=True):
        np.testing.assert_array_equal(a, b)


def test_heading_chunks_do_not_change_the_result(small, monkeypatch):
    """The sweep's chunks of heading pairs (a memory bound) give the same P_t and derivative."""
    import adjointdoc.detection.sweep as sweep

    # 8 intervals, 2 windows of 4, one speed: two heading pairs per chunk by default
    sc = small_scenario(n_headings=8, n_speeds=1, horizon_hours=4.0, window_hours=2.0,
                        window_stride_intervals=4)
    model, grid = TargetModel.from_scenario(sc), sc.grid
    phi = moving_blob(grid, model.n_intervals) + 0.3 / grid.area
    P, d, _ = probability_and_derivative(phi, model, grid)
    c = coverage(phi, model, grid)
    chunks = [c[1] - c[0] for c in sweep._coverage_chunks(*sweep._series(
        phi, model, grid, "double")[:4], 1, kd.correlate)]
    assert chunks == [2, 2]
    monkeypatch.setattr(sweep, "_CHUNK_BYTES", 1)  # one heading pair per chunk
    P1, d1, _ = probability_and_derivative(phi, model, grid)
    assert P1 == pytest.approx(P, rel=1e-14)
    np.testing.assert_allclose(d1, d, rtol=1e-13, atol=1e-16 * np.max(np.abs(d)))
    # bit for bit on scipy.fft; to round-off on ducc0, whose y pass puts columns of
    # several spectra of a batch into one SIMD vector (a spectrum's rounding depends
    # on its batch)
    with transforms.use_backend("scipy"):
        one_pair = coverage(phi, model, grid)
        monkeypatch.undo()  # the default chunks again
        np.testing.assert_array_equal(coverage(phi, model, grid), one_pair)
        monkeypatch.setattr(sweep, "_CHUNK_BYTES", 1)
    np.testing.assert_allclose(coverage(phi, model, grid), c, rtol=0,
                               atol=1e-14 * np.abs(c).max())
    assert [c[1] - c[0] for c in sweep._coverage_chunks(*sweep._series(
        phi, model, grid, "double")[:4], 1, kd.correlate)] == [1, 1, 1, 1]


@pytest.mark.parametrize("precision", ["double", "single"])
def test_streamed_kernel_spectra_give_the_same_numbers(precision):
    """Spectra over the memory budget are transformed chunk by chunk: the same numbers, bit for bit.

    A fresh model (so no planes are cached) is swept with a budget of 0 bytes,
    then with the default, which keeps the planes; coverage, P_t and the
    derivative agree exactly, the streamed sweep never builds the kept planes,
    and a later sweep with budget 0 uses the kept ones (they are not dropped).
    """
    from adjointdoc.detection import kernels as kk

    sc = small_scenario(n_headings=8, n_speeds=2, horizon_hours=4.0, window_hours=2.0,
                        window_stride_intervals=4)
    model, grid = TargetModel.from_scenario(sc), sc.grid
    phi = moving_blob(grid, model.n_intervals) + 0.3 / grid.area
    ks = kk.spectra(model, grid)
    assert 0 < ks.piece_nbytes(precision) <= kk.SPECTRA_BYTES
    streamed = (probability_and_derivative(phi, model, grid, precision=precision,
                                           spectra_bytes=0),
                coverage(phi, model, grid, precision=precision, spectra_bytes=0))
    assert not ks.kept(precision) and not ks.kept("double")
    assert len(ks._raster) == 4 * 2  # heading pairs x speeds, rasterised once
    (P0, d0, _), c0 = streamed
    P1, d1, _ = probability_and_derivative(phi, model, grid, precision=precision)
    assert ks.kept(precision)
    assert P1 == P0
    np.testing.assert_array_equal(d1, d0)
    np.testing.assert_array_equal(coverage(phi, model, grid, precision=precision), c0)
    # the planes of a chunk are those of the kept planes, bit for bit
    shape = (1, *ks.plane_shape(False)[1:])
    fresh = kk.KernelSpectra(model, grid)
    dtype = np.float32 if precision == "single" else np.float64
    buf = (np.empty(shape, dtype), np.empty(shape, dtype))
    re, im = ks.planes(False, precision)
    for j in range(4):
        a, b = fresh.pieces(j, j + 1, precision, buf)
        np.testing.assert_array_equal(a, re[j : j + 1])
        np.testing.assert_array_equal(b, im[j : j + 1])
    assert probability(phi, model, grid, precision=precision, spectra_bytes=0) == P1


def test_streamed_spectra_in_one_pair_chunks(monkeypatch):
    """Streamed spectra, one heading pair per chunk (the chunk buffer reused), as kept ones.

    On scipy.fft the chunkings agree bit for bit (see the chunk test above).
    """
    import adjointdoc.detection.sweep as sweep
    from adjointdoc.detection.kernels import spectra

    sc = small_scenario(n_headings=8, n_speeds=2, horizon_hours=4.0, window_hours=2.0,
                        window_stride_intervals=4)
    model, grid = TargetModel.from_scenario(sc), sc.grid
    phi = moving_blob(grid, model.n_intervals) + 0.3 / grid.area
    with transforms.use_backend("scipy"):
        monkeypatch.setattr(sweep, "_CHUNK_BYTES", 1)
        P0, d0, _ = probability_and_derivative(phi, model, grid, spectra_bytes=0)
        c0 = coverage(phi, model, grid, spectra_bytes=0)
        assert not spectra(model, grid).kept("double")  # streamed, not kept
        monkeypatch.undo()
        P1, d1, _ = probability_and_derivative(phi, model, grid)
        c1 = coverage(phi, model, grid)
    assert P0 == P1
    np.testing.assert_array_equal(d0, d1)
    np.testing.assert_array_equal(c0, c1)


def test_kernel_spectra_equal_the_padded_rfft2():
    """The pruned kernel transform (the x pass on the kernel's rows only) is rfft2, bit for bit."""
    import scipy.fft as sfft

    from adjointdoc.detection import kernels as kk

    sc = small_scenario(n_headings=8, n_speeds=2)
    model, grid = TargetModel.from_scenario(sc), sc.grid
    ks = kk.KernelSpectra(model, grid)
    re, im = ks.planes(False, "double")
    Py, Px = ks.shape
    for j in range(4):
        for v in range(2):
            K, (oy, ox) = kk.piece_kernels(model, grid, j, v)
            pad = np.zeros((K.shape[0], Py, Px))  # offset d at index d mod P, |d| < n
            for a in range(K.shape[1]):
                for b in range(K.shape[2]):
                    dy, dx = oy + a, ox + b
                    if abs(dy) < grid.ny and abs(dx) < grid.nx:
                        pad[:, dy % Py, dx % Px] += K[:, a, b]
            ref = sfft.rfft2(pad).reshape(K.shape[0], -1)
            np.testing.assert_array_equal(re[j, v], ref.real)
            np.testing.assert_array_equal(im[j, v], ref.imag)


@pytest.mark.parametrize("bad", [-1, 1.5, True, "big"])
def test_spectra_budget_is_checked(small, bad):
    sc, model, grid = small
    phi = moving_blob(grid, model.n_intervals)
    with pytest.raises(ConfigError, match="spectra_bytes.*integer >= 0"):
        probability(phi, model, grid, spectra_bytes=bad)
    with pytest.raises(ConfigError, match="spectra_bytes"):
        TrackDetectionObjective(model, spectra_bytes=bad)


# ---------------------------------------------------------- FFT backends
@pytest.mark.parametrize("backend", transforms.available_backends())
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("scratch", [False, True])
def test_padded_transforms_match_numpy(backend, dtype, scratch):
    """Both backends' padded row transforms equal NumPy's rfft2 / irfft2 of the padded rows."""
    rng = np.random.default_rng(3)
    B, ny, nx, Py, Px = 3, 7, 6, 12, 10
    cplx = np.result_type(dtype, 1j)
    x = rng.standard_normal((B, ny, nx)).astype(dtype)
    xp = np.zeros((B, Py, Px))
    xp[:, :ny, :nx] = x
    ref = np.fft.rfft2(xp)
    tol = 1e-13 if dtype == np.float64 else 3e-6
    Y = np.full((B, Py, Px // 2 + 1), np.nan, dtype=cplx)
    pad = np.zeros((B + 1, ny, Px), dtype=dtype) if scratch else None
    with transforms.use_backend(backend):
        got = transforms.rfft_rows_into(x, Y, Px, 1, pad)
        assert got.dtype == cplx
        np.testing.assert_allclose(got, ref, atol=tol * np.abs(ref).max())
        Z = ref.astype(cplx)
        out = np.empty((B + 1, ny, Px), dtype=dtype) if scratch else None
        back = transforms.irfft_rows(Z, Px, ny, 1, out)
    assert back.shape == (B, ny, Px) and back.dtype == dtype
    np.testing.assert_allclose(back[..., :nx], x, atol=tol * np.abs(x).max())
    np.testing.assert_allclose(back, np.fft.irfft2(ref, s=(Py, Px))[:, :ny], atol=tol * 10)


needs_two_backends = pytest.mark.skipif(len(transforms.available_backends()) < 2,
                                        reason="ducc0 is not installed (extra 'fast')")


@needs_two_backends
def test_fft_backends_give_the_same_sweep(small):
    """P_t, its derivative and the coverage agree to round-off on every installed backend."""
    sc, model, grid = small
    phi = moving_blob(grid, model.n_intervals) + 0.3 / grid.area
    runs = {}
    for name in transforms.available_backends():
        with transforms.use_backend(name):
            runs[name] = (*probability_and_derivative(phi, model, grid)[:2],
                          coverage(phi, model, grid))
    P, d, c = runs["scipy"]
    for name, (P1, d1, c1) in runs.items():
        assert P1 == pytest.approx(P, rel=1e-13), name
        np.testing.assert_allclose(d1, d, rtol=0, atol=1e-13 * np.abs(d).max())
        np.testing.assert_allclose(c1, c, rtol=0, atol=1e-13 * np.abs(c).max())
    assert transforms.backend() == transforms.available_backends()[0]


def test_fft_backend_errors(monkeypatch):
    """An unknown backend, or ducc0 when it is not installed, is refused with the fix."""
    with pytest.raises(ConfigError, match="unknown; choose one of"):
        with transforms.use_backend("fftw"):
            pass
    monkeypatch.setattr(transforms, "ducc0", None)
    assert transforms.available_backends() == ("scipy",)
    with pytest.raises(ConfigError, match=r"adjointdoc\[fast\]"):
        with transforms.use_backend("ducc0"):
            pass


@needs_two_backends
def test_fft_backend_choice_is_per_thread():
    """A use_backend block in one thread does not switch the sweeps of another."""
    import threading

    default = transforms.backend()
    other = "scipy"
    assert default == "ducc0"
    seen = []
    with transforms.use_backend(other):
        t = threading.Thread(target=lambda: seen.append(transforms.backend()))
        t.start()
        t.join()
        assert transforms.backend() == other
    assert seen == [default]
    assert transforms.backend() == default
