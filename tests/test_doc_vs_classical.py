"""Smoke test of the DOC-vs-classical race (the study itself is studies/doc_vs_classical.py)."""

from __future__ import annotations

import numpy as np
import pytest

from adjointdoc.errors import ConfigError

pytest.importorskip("casadi")


def tiny():
    from adjointdoc.scenario import Scenario

    # gamma = 1 so that three agents detect something: P_t > 0 makes the checks bite
    return Scenario.quick(nx=24, ny=22, horizon_hours=4.0, n_headings=4, n_speeds=1, gamma=1)


def test_schedule_and_time_to_fraction():
    from adjointdoc.classical import schedule, time_to_fraction, time_to_level

    assert schedule(10, 2.0) == [0, 1, 2, 4, 8, 10]
    assert schedule(3, 1.25) == [0, 1, 2, 3]
    t = np.array([1.0, 2.0, 3.0, np.nan])
    assert time_to_fraction(t, [0.1, 0.96, 1.0, np.nan], 0.95) == 2.0
    assert time_to_fraction(t, [0.1, 0.9, 1.0, np.nan], 0.95) == 3.0
    assert np.isnan(time_to_fraction([np.nan], [np.nan]))
    assert time_to_level(t, [0.1, 0.5, 0.7, np.nan], 0.5) == 2.0
    assert np.isnan(time_to_level(t, [0.1, 0.5, 0.7, np.nan], 0.8))


def test_classical_history_records_the_iterates():
    from adjointdoc.classical import initial_positions, solve_classical

    sc = tiny().replace(n_agents=3)
    x0 = initial_positions(sc, 3, sc.seed + 7)
    r = solve_classical(sc, n_tracks=20, maxiter=6, n_eval_tracks=200, start=x0,
                        record=(0, 2))
    its = [h["iteration"] for h in r.history]
    assert its == [0, 2, r.iterations] and r.iterations == 6
    t = [h["seconds"] for h in r.history]
    assert np.all(np.diff(t) > 0) and t[-1] == r.seconds
    # iteration 0 is the agents standing still at the start; the last is the solution
    still = np.repeat(x0[None], r.times.size, axis=0)
    np.testing.assert_allclose(r.history[0]["positions"], still, atol=1e-6)
    np.testing.assert_array_equal(r.history[-1]["positions"], r.positions)
    assert r.history[0]["objective"] == pytest.approx(r.P_t_surrogate_initial, rel=1e-9)
    with pytest.raises(ConfigError, match="max_seconds=0 must be positive"):
        solve_classical(sc, max_seconds=0)


def test_race_smoke(tmp_path, monkeypatch):
    from adjointdoc.classical import race
    from adjointdoc.detection import TargetModel, probability
    from adjointdoc.scenario import random_mixture_density

    sc = tiny()
    ds = race((3,), sc, doc_maxiter=3, classical={"maxiter": 8, "n_tracks": 20},
              classical_seconds=30.0, n_eval_tracks=1000, echo=False)
    assert list(ds.solver.values) == ["classical", "doc"]
    for m in ("classical", "doc"):
        r = ds.sel(n_agents=3, solver=m)
        ok = np.isfinite(r.seconds.values)
        assert r.iteration.values[0] == 0 and np.all(np.diff(r.seconds.values[ok]) > 0)
        assert 0 < float(r.best_P_t) <= 1
        assert float(r.best_P_t) == np.nanmax(r.P_t.values)
        assert float(r.seconds_to_fraction) <= float(r.seconds_total)
        # the common line is at most either solver's own line
        assert float(r.seconds_to_common) <= float(r.seconds_to_fraction)
        assert float(r.seconds_to_gain) <= float(r.seconds_total)
    # DOC's first checkpoint is u = 0: the density stays the random start mixture
    model = TargetModel.from_scenario(sc.replace(n_agents=3))
    P0 = probability(random_mixture_density(sc), model, sc.grid)
    assert float(ds.P_t_analytic.sel(n_agents=3, solver="doc")[0]) == pytest.approx(P0, rel=1e-12)
    assert np.isnan(ds.P_t_analytic.sel(solver="classical")).all()
    assert ds.attrs["eval_seed"] == 777_001 and float(ds.agent_seconds[0]) > 0
    # benchmarks/run.py reports the crossovers of a stored race under its stable keys
    import sys
    from pathlib import Path

    from adjointdoc.io import write_netcdf

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import run as bench_run

    path = write_netcdf(ds, tmp_path / "race.nc")
    monkeypatch.setattr(bench_run, "RACE_FILE", path)
    got = bench_run.race(False)
    assert got["n_agents"] == [3] and "read from" in got["source"]
    for key, (attr, _) in bench_run.RACE_KEYS.items():
        assert got[key] == pytest.approx(ds.attrs[attr], nan_ok=True)
    # with one N every crossover is 3 or NaN: distinct values check that each key
    # reads its own attribute
    import adjointdoc.classical as classical

    def distinct(d, fraction):
        return d.assign_attrs({attr: float(i + 10)
                               for i, (attr, _) in enumerate(bench_run.RACE_KEYS.values())})

    monkeypatch.setattr(classical, "summarize", distinct)
    got = bench_run.race(False)
    assert [got[k] for k in bench_run.RACE_KEYS] == [10.0, 11.0, 12.0]
    monkeypatch.setattr(bench_run, "RACE_FILE", tmp_path / "none.nc")
    assert "no race result" in bench_run.race(False)["skipped"]
    with pytest.raises(ConfigError, match=r"Ns=\[2\] are below gamma=3"):
        race((2,), sc.replace(gamma=3))
