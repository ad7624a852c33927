"""The joint optimum of the deployment and the control."""

from __future__ import annotations

import numpy as np
import pytest
from test_initial_density import small_scenario

from adjointdoc.checkpoint import load_checkpoint
from adjointdoc.controls import project
from adjointdoc.doc import doc_functional, solve_adjoint_doc, solve_static_optimum
from adjointdoc.errors import ShapeError, ValidationError
from adjointdoc.joint import frank_wolfe_gap, solve_joint_optimum
from adjointdoc.optimize import Checkpointing


@pytest.fixture(scope="module")
def chain():
    """The static optimum, DOC from it, and the joint optimum from DOC's point."""
    sc = small_scenario()
    static = solve_static_optimum(sc, levels=1)
    doc, _ = solve_adjoint_doc(sc, phi0=static.density, levels=1, maxiter=200)
    joint, J = solve_joint_optimum(sc, phi0=static.density, u0=doc.u, levels=1, maxiter=400)
    return sc, static, doc, joint, J


def test_frank_wolfe_gap_is_the_largest_first_order_decrease():
    sc = small_scenario()
    J = doc_functional(sc)
    rng = np.random.default_rng(1)
    g, u_max = sc.grid, sc.u_max_kmh
    u = project(rng.normal(0, u_max, J.problem.control_shape), u_max)
    phi = g.normalize(rng.random(g.shape))
    dphi, du = rng.normal(size=g.shape), rng.normal(size=u.shape)
    gap = frank_wolfe_gap(dphi, phi, du, u, u_max, g.cell_area)
    # the maximiser: a point mass in the cell of least dphi, and -u_max du/|du| per cell
    psi = np.zeros(g.shape)
    psi.flat[np.argmin(dphi)] = 1.0 / g.cell_area
    v = -u_max * du / np.sqrt(np.sum(du * du, axis=1, keepdims=True))
    best = np.sum(dphi * (phi - psi)) + np.sum(du * (u - v))
    assert abs(gap - best) <= 1e-12 * abs(best)
    for _ in range(30):  # no feasible point does better
        psi_r = g.normalize(rng.random(g.shape))
        v_r = project(rng.normal(0, u_max, u.shape), u_max)
        assert np.sum(dphi * (phi - psi_r)) + np.sum(du * (u - v_r)) <= gap


def test_joint_optimum_beats_doc_from_the_static_optimum_which_beats_the_static(chain):
    sc, static, doc, joint, J = chain
    assert (static.status, doc.status, joint.status) == ("converged",) * 3, joint.message
    # -J = P_t - effort; each is at least the one before: they are feasible points
    assert -joint.J > -doc.J > static.P_t
    assert abs(sc.grid.integrate(joint.phi0) - 1.0) < 1e-12 and joint.phi0.min() >= 0
    assert np.max(np.sqrt(np.sum(joint.u**2, axis=1))) <= sc.u_max_kmh * (1 + 1e-12)
    np.testing.assert_array_equal(J.phi0, joint.phi0)
    assert J.value(joint.u) == joint.J
    assert np.all(np.diff(joint.history["objective"]) <= 0)  # monotone descent


def test_joint_optimum_keeps_the_deployment_in_its_mask():
    sc = small_scenario()
    X, _ = sc.grid.mesh()
    mask = X < sc.Lx / 3
    res, _ = solve_joint_optimum(sc, mask=mask, levels=1, maxiter=60)
    assert np.all(res.phi0[~mask] == 0)
    assert abs(sc.grid.integrate(res.phi0) - 1.0) < 1e-12
    with pytest.raises(ShapeError, match="mask has shape"):
        solve_joint_optimum(sc, mask=mask[:, :-1], levels=1, maxiter=1)
    with pytest.raises(ValidationError, match="outside the mask"):
        solve_joint_optimum(sc, mask=mask, phi0=sc.grid.uniform(), levels=1, maxiter=1)


def test_interrupted_joint_solve_resumes_to_the_same_iterates(tmp_path):
    sc = small_scenario(nx=24, ny=22)
    whole, _ = solve_joint_optimum(sc, levels=2, maxiter=40)
    path = tmp_path / "joint.npz"

    def stop_at(it, u, J, r):
        if u.shape[-1] == 24 and it == 7:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        solve_joint_optimum(sc, levels=2, maxiter=40, callback=stop_at,
                            checkpointing=Checkpointing(path, every=3))
    ck = load_checkpoint(path)
    assert (ck.method, ck.reason, ck.iteration) == ("joint", "interrupted", 7)
    again, _ = solve_joint_optimum(sc, levels=2, maxiter=40,
                                   checkpointing=Checkpointing(path, resume=path))
    assert again.J == whole.J and again.n_iter == whole.n_iter
    np.testing.assert_array_equal(again.phi0, whole.phi0)
    np.testing.assert_array_equal(again.u, whole.u)
    assert load_checkpoint(path).reason == "final"
