"""Baselines of Table I (the random row's readings, calibration) and study variants."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import erf

from adjointdoc.baselines import (
    PAPER_RANDOM,
    READINGS,
    calibrate,
    random_mixture,
    random_row,
)
from adjointdoc.detection import TargetModel, probability
from adjointdoc.errors import ConfigError, ValidationError
from adjointdoc.scenario import Scenario, random_mixture_density, uniform_mixture_density
from adjointdoc.studies import Study

SMALL = Scenario.quick(nx=24, ny=22, n_headings=4, n_speeds=1, horizon_hours=4.0,
                       kernel_supersample=2)


def test_default_reading_is_the_table_one_random_baseline():
    for seed in (0, 7, SMALL.seed):
        np.testing.assert_array_equal(random_mixture(SMALL, seed=seed),
                                      random_mixture_density(SMALL, seed=seed))


@pytest.mark.parametrize("reading", list(READINGS))
def test_every_reading_is_a_density(reading):
    means, weights, truncation = READINGS[reading]
    phi = random_mixture(SMALL, seed=3, means=means, weights=weights, truncation=truncation)
    g = SMALL.grid
    assert phi.min() >= 0 and abs(g.integrate(phi) - 1.0) < 1e-12


def test_mass_outside_lost_weighs_each_component_by_its_mass_in_the_region():
    g, s = SMALL.grid, SMALL.component_sigma_km
    rng = np.random.default_rng(5)
    mu = rng.uniform([0, 0], [g.Lx, g.Ly], size=(SMALL.n_components, 2))
    w = rng.uniform(0, 1, SMALL.n_components)
    inside = 0.25 * ((erf((g.Lx - mu[:, 0]) / (np.sqrt(2) * s)) - erf(-mu[:, 0] / (np.sqrt(2) * s)))
                     * (erf((g.Ly - mu[:, 1]) / (np.sqrt(2) * s))
                        - erf(-mu[:, 1] / (np.sqrt(2) * s))))
    ref = sum(wj * mj * g.gaussian((m[0], m[1]), s**2)
              for wj, mj, m in zip(w, inside, mu, strict=True))
    phi = random_mixture(SMALL, seed=5, truncation="lost")
    np.testing.assert_allclose(phi, g.normalize(ref), rtol=1e-12, atol=1e-16)


def test_random_row_statistics_and_the_papers_value():
    rows = random_row(SMALL, range(4), readings={k: READINGS[k] for k in list(READINGS)[:2]})
    model = TargetModel.from_scenario(SMALL)
    for r in rows:
        assert r.P_t.shape == (4,)
        assert r.low == r.P_t.min() <= r.mean <= r.P_t.max() == r.high
        assert r.below_paper == np.mean(r.P_t <= PAPER_RANDOM)
    means, weights, truncation = READINGS[rows[1].reading]
    p2 = probability(random_mixture(SMALL, seed=2, means=means, weights=weights,
                                    truncation=truncation), model, SMALL.grid)
    assert rows[1].P_t[2] == pytest.approx(p2, rel=1e-14)
    with pytest.raises(ValidationError, match="seeds is empty"):
        random_row(SMALL, [])


def test_calibrate_hits_the_uniform_target():
    # the rasterised kernels make P_uniform(Vmax) a fine staircase (coarse here, with
    # 2 x 2 sub-samples per cell): the root is found to the height of one step
    sc, p = calibrate(SMALL, 0.25, xtol=1e-5)
    direct = probability(uniform_mixture_density(sc), TargetModel.from_scenario(sc), sc.grid)
    assert p == direct and abs(p - 0.25) < 2e-3
    fine = SMALL.replace(kernel_supersample=6)
    sc, p = calibrate(fine, 0.25, xtol=1e-5)
    assert abs(p - 0.25) < 2e-4
    with pytest.raises(ValidationError, match="both on one side of the target"):
        calibrate(SMALL, 0.999)


def test_heading_turn_rotates_the_mean_heading_at_its_rate():
    sc = Scenario.quick(heading_modes=1, heading_kappa=20.0, n_headings=64,
                        heading_drift_rad_per_sqrt_hour=0.0, heading_turn_deg_per_hour=10.0)
    m = TargetModel.from_scenario(sc)
    mean = np.angle(np.sum(m.heading_pdf * np.exp(1j * m.heading)[None], axis=1))
    step = np.rad2deg(np.angle(np.exp(1j * np.diff(mean))))
    # windows start every 2 h: the mean turns by 20 degrees between them
    np.testing.assert_allclose(step, 20.0, atol=1e-6)
    assert Scenario.two_lanes().heading_modes == 2
    with pytest.raises(ValidationError, match="heading_turn_deg_per_hour"):
        Scenario(heading_turn_deg_per_hour=1000.0)


def _study(**extra):
    d = {"name": "v", "methods": ["uniform"], "quick": True,
         "scenario": {"nx": 12, "ny": 11, "n_headings": 4, "n_speeds": 1, "horizon_hours": 4.0,
                      "heading_modes": 1},
         "sweep": {"heading_kappa": [0.0, 4.0]},
         "variants": {"still": {"heading_turn_deg_per_hour": 0.0},
                      "turning": {"heading_turn_deg_per_hour": 30.0}}, **extra}
    return Study.from_dict(d)


def test_study_variants_and_calibration():
    st = _study(calibrate={"key": "speed_max_kmh", "uniform": 0.3})
    assert st.dims == ("heading_kappa", "variant") and st.shape == (2, 2, 1)
    assert "variant (2 values)" in st.sweep_text()
    cases = st.cases()
    assert [c["point"]["variant"] for c in cases] == ["still", "turning"] * 2
    assert cases[1]["scenario"]["heading_turn_deg_per_hour"] == 30.0
    for c in cases:
        sc = Scenario.from_dict(c["scenario"])
        p = probability(uniform_mixture_density(sc), TargetModel.from_scenario(sc), sc.grid)
        assert p == pytest.approx(0.3, abs=2e-3)
    with pytest.raises(ConfigError, match="calibrate key 'gamma' must be a float"):
        _study(calibrate={"key": "gamma", "uniform": 0.2})
    with pytest.raises(ConfigError, match=r"variant 'bad'.*heading_turn_deg_per_hour"):
        _study(variants={"bad": {"heading_turn_deg_per_hour": 1e4}})
    with pytest.raises(ConfigError, match="must be a table with exactly 'key' and 'uniform'"):
        _study(calibrate={"key": "speed_max_kmh"})
