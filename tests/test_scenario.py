"""Tests of the Section VI scenario configuration and the baseline densities."""

from __future__ import annotations

import numpy as np
import pytest

from adjointdoc.errors import ConfigError, ValidationError
from adjointdoc.grid import Grid
from adjointdoc.scenario import (
    Scenario,
    gaussian_mixture,
    random_mixture_density,
    uniform_mixture_density,
)


def test_defaults_are_the_paper_values():
    sc = Scenario()
    assert (sc.n_agents, sc.sensor_range_km, sc.gamma) == (50, 4.0, 3)
    assert (sc.Lx, sc.Ly, sc.horizon_hours, sc.interval_minutes) == (90.0, 82.51, 12.0, 10.0)
    assert (sc.sensor_step_seconds, sc.n_components) == (10.0, 20)
    assert sc.n_intervals == 72 and sc.nx >= 128 and sc.ny >= 128
    assert sc.window_intervals * sc.interval_hours == pytest.approx(sc.window_hours)
    # an AUV cruises at 1.5-2 m/s
    assert 2.0 * 3.6 >= sc.u_max_kmh >= 1.5 * 3.6
    g = sc.grid
    assert isinstance(g, Grid) and g.shape == (sc.ny, sc.nx) and g.Lx == sc.Lx


def test_toml_round_trip(tmp_path):
    sc = Scenario().replace(gamma=2, detection_form="binomial", component_sigma_km=7.5)
    path = tmp_path / "scenario.toml"
    sc.to_toml(path)
    back = Scenario.from_toml(path)
    assert back == sc and back.to_dict() == sc.to_dict()
    # a hand-written subset keeps the defaults
    path.write_text("n_agents = 40\nLx = 100\n")
    part = Scenario.from_toml(path)
    assert part.n_agents == 40 and part.Lx == 100.0 and isinstance(part.Lx, float)
    assert part.gamma == Scenario().gamma
    path.write_text("n_agents = = 3\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        Scenario.from_toml(path)


def test_from_dict_unknown_key_suggests_the_close_one():
    with pytest.raises(
        ConfigError, match=r"unknown scenario key 'sensor_rang_km'.*'sensor_range_km'"
    ):
        Scenario.from_dict({"sensor_rang_km": 3.0})
    with pytest.raises(ConfigError, match="Allowed keys: n_agents, sensor_range_km"):
        Scenario.from_dict({"zzz": 1})
    with pytest.raises(ConfigError, match="unknown scenario key 'gama'"):
        Scenario().replace(gama=2)


def test_from_dict_wrong_type_names_key_value_and_type():
    with pytest.raises(ConfigError, match=r"n_agents='50' has type str; expected int"):
        Scenario.from_dict({"n_agents": "50"})
    with pytest.raises(ConfigError, match=r"gamma=3.5 has type float; expected int"):
        Scenario.from_dict({"gamma": 3.5})
    with pytest.raises(ConfigError, match=r"scheme=1 has type int; expected str"):
        Scenario.from_dict({"scheme": 1})
    with pytest.raises(ConfigError, match="expected float"):
        Scenario.from_dict({"Lx": True})


def test_overrides_parse_to_field_types():
    sc = Scenario().with_overrides(
        ["n_agents=40", "sensor_range_km=3.5", "detection_form=binomial", " limiter = minmod "]
    )
    assert sc.n_agents == 40 and isinstance(sc.n_agents, int)
    assert sc.sensor_range_km == 3.5 and sc.detection_form == "binomial"
    assert sc.limiter == "minmod"
    with pytest.raises(ConfigError, match="not of the form key=value"):
        Scenario().with_overrides(["n_agents"])
    with pytest.raises(ConfigError, match=r"n_agents='4.5' cannot be parsed as int"):
        Scenario().with_overrides(["n_agents=4.5"])
    with pytest.raises(ConfigError, match="Did you mean 'gamma'"):
        Scenario().with_overrides(["gamm=2"])


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"gamma": 60}, r"gamma=60 must lie in 1 <= gamma <= n_agents=50"),
        ({"sensor_range_km": 0.0}, r"sensor_range_km=0.0 must be positive"),
        ({"window_hours": 13.0}, r"window_hours=13.0 is longer than the horizon"),
        ({"window_hours": 0.25}, r"not a whole number of control intervals"),
        ({"u_max_kmh": -1.0}, r"u_max_kmh=-1.0 must be positive"),
        ({"speed_max_kmh": 5.0}, r"speed_max_kmh=5.0 must be >= speed_min_kmh"),
        ({"n_headings": 7}, r"n_headings=7 must be even"),
        ({"horizon_hours": 12.1}, r"not a whole number of intervals"),
        ({"sensor_step_seconds": 900.0}, r"exceeds the control interval"),
        ({"control_effort": -1e-3}, r"control_effort=-0.001 must be >= 0"),
    ],
)
def test_validation_messages(kw, match):
    with pytest.raises(ValidationError, match=match):
        Scenario(**kw)


def test_unknown_strategy_name_is_a_config_error_with_suggestion():
    with pytest.raises(ConfigError, match=r"unknown scheme 'muscle': .*did you mean 'muscl'"):
        Scenario(scheme="muscle")
    with pytest.raises(ConfigError, match=r"unknown detection_form 'gauss': allowed values are "
                                          r"\['poisson', 'binomial'\]"):
        Scenario(detection_form="gauss")


def test_quick_is_a_reduced_copy():
    q = Scenario.quick()
    full = Scenario()
    assert q.nx * q.ny < full.nx * full.ny and q.n_headings < full.n_headings
    for k in ("n_agents", "gamma", "window_hours", "speed_min_kmh", "speed_max_kmh", "Lx"):
        assert getattr(q, k) == getattr(full, k)
    assert Scenario.quick(nx=20).nx == 20


def test_baselines_are_normalised_densities():
    sc = Scenario.quick()
    g = sc.grid
    for phi in (uniform_mixture_density(sc), random_mixture_density(sc)):
        assert phi.shape == g.shape and np.all(phi >= 0)
        assert g.integrate(phi) == pytest.approx(1.0, rel=1e-12)
    r1 = random_mixture_density(sc, seed=3)
    assert np.array_equal(r1, random_mixture_density(sc, seed=3))
    assert not np.allclose(r1, random_mixture_density(sc, seed=4))
    # the 5 x 4 layout is mirror symmetric on a grid that is itself symmetric
    u = uniform_mixture_density(sc)
    np.testing.assert_allclose(u, u[::-1, ::-1], rtol=1e-10)


def test_gaussian_mixture_validates():
    g = Grid(16, 12, 10.0, 8.0)
    with pytest.raises(ValidationError, match=r"means has shape \(3,\); expected \(z, 2\)"):
        gaussian_mixture(g, np.zeros(3), np.ones(3), 1.0)
    with pytest.raises(ValidationError, match="weights has shape"):
        gaussian_mixture(g, np.zeros((3, 2)), np.ones(2), 1.0)
    with pytest.raises(ValidationError, match="sigma=0"):
        gaussian_mixture(g, np.zeros((1, 2)), np.ones(1), 0)
    one = gaussian_mixture(g, np.array([[5.0, 4.0]]), np.array([2.0]), 1.5)
    np.testing.assert_allclose(one, g.gaussian((5.0, 4.0), 2.25), rtol=1e-12)
