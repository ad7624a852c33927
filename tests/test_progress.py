"""Progress of `adjointdoc run`: P_t at every iterate, the ETA, tqdm or plain lines."""

from __future__ import annotations

import io
import re

import numpy as np
import pytest

from adjointdoc import progress as progress_mod
from adjointdoc.detection import probability
from adjointdoc.doc import doc_functional
from adjointdoc.optimize import minimize
from adjointdoc.progress import RunProgress, format_seconds, probability_tracker
from adjointdoc.scenario import Scenario

SC = Scenario.quick(nx=24, ny=24, horizon_hours=2.0, n_headings=4, n_speeds=1,
                    kernel_supersample=2)


@pytest.mark.parametrize("method", ["lbfgsb", "fbsm"])
def test_plain_lines_show_the_exact_p_t_of_every_iterate(method):
    J = doc_functional(SC, eps=1e-4)  # an effort term: J is not -P_t
    ref = doc_functional(SC, eps=1e-4)
    out = io.StringIO()
    prog = RunProgress(3, probability=probability_tracker(J), tty=False, out=out)
    iterates = []

    def cb(it, u, Jv, r):
        iterates.append(u.copy())
        prog(it, u, Jv, r)

    res = minimize(J, J.problem.zero_control(), method=method, maxiter=3, callback=cb)
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("set-up (detection kernels and spectra, first forward")
    shown = [float(m) for m in re.findall(r"P_t = ([0-9.]+)", out.getvalue())]
    assert len(shown) == len(iterates) == res.n_iter + 1
    for p, u in zip(shown, iterates, strict=True):
        # an independent evaluation of the same iterate, to the 4 digits shown
        assert p == pytest.approx(probability(ref.state(u), ref.objective.terms[0][1].model,
                                              SC.grid, velocity=u), abs=5e-5)
    assert re.match(r"iteration 0/3: P_t = [0-9.]+, projected residual \S+, \S+ s$", lines[1])
    assert re.search(r"iteration 1/3: .*, ETA <= \S+", lines[2])
    # the wrapped objective changes neither J nor its description
    assert res.J == pytest.approx(ref.value(res.u), rel=1e-13)
    assert J.objective.describe() == ref.objective.describe()


def test_tracker_at_a_control_not_just_evaluated():
    J = doc_functional(SC)
    p_t = probability_tracker(J)
    u = np.full(J.problem.control_shape, 1.5)
    direct = probability(J.state(u), J.objective.terms[0][1].term.model, SC.grid, velocity=u)
    assert p_t(u) == pytest.approx(direct, rel=1e-13)  # computed, not remembered
    J.value_and_derivative(u)
    assert p_t(u) == pytest.approx(direct, rel=1e-13)  # remembered


def test_eta_is_the_rate_times_the_iterations_left(monkeypatch):
    clock = iter([0.0, 10.0, 12.0, 18.0])
    monkeypatch.setattr(progress_mod.time, "perf_counter", lambda: next(clock))
    out = io.StringIO()
    prog = RunProgress(10, tty=False, out=out)  # t0 = 0
    u = np.zeros(1)
    prog(0, u, -0.5, 1.0)  # t = 10: the set-up took 10 s
    prog(1, u, -0.6, 0.5)  # t = 12: 2 s per iteration, 9 left
    prog(2, u, -0.7, 0.2)  # t = 18: 4 s per iteration, 8 left
    lines = out.getvalue().splitlines()
    assert lines[0].endswith(": 10 s")
    assert lines[1] == "iteration 0/10: J = -0.5, projected residual 1, 10 s"
    assert lines[2] == "iteration 1/10: J = -0.6, projected residual 0.5, 12 s, ETA <= 18 s"
    assert lines[3].endswith("18 s, ETA <= 32 s")


def test_tqdm_bar_on_a_terminal():
    out = io.StringIO()
    prog = RunProgress(4, tty=True, out=out, label="lbfgsb")
    for it in range(3):
        prog(it, np.zeros(1), -0.1 * it, 10.0 ** -it)
    prog.close()
    text = out.getvalue()
    assert "set-up (detection kernels" in text
    assert re.search(r"lbfgsb:\s+50%.*2/4.*J=-0.2, residual=1.00e-02", text)


@pytest.mark.parametrize("s, text", [(4.3, "4.3 s"), (42, "42 s"), (185, "3 min 05 s"),
                                     (7620, "2 h 07 min")])
def test_format_seconds(s, text):
    assert format_seconds(s) == text
