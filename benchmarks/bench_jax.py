"""The Numba gradient against ``jax.grad`` of the same donor-cell discretisation.

Run ``python benchmarks/bench_jax.py [--n 256] [--steps 100]``. JAX is an
optional benchmark dependency (``pip install -e .[bench]``); without it
:func:`measure` returns a skip message instead of figures.

The problem is the same on both sides: a 256^2 grid, donor cell with forward
Euler, one substep per control interval (100 intervals, a new velocity field
every step), and the terminal cost ``J = dA sum phi_T g``. JAX differentiates
its own ``lax.scan`` of the step (CPU, float64, jitted, compile time not
counted); adjointdoc runs ``ReducedFunctional.value_and_derivative`` (one
forward solve and the exact discrete adjoint). Both derivatives are compared,
so the race is between two programs that compute the same numbers.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

#: pause before each timed call (s): XLA's worker threads spin for a while after a
#: call returns, and a threaded Numba run that starts at once shares its cores
#: with them (measured: 0.072 s right after a JAX call, 0.049 s 50 ms later)
SETTLE = 0.1


def _best(fs, repeat: int) -> list[float]:
    """Best time of each function over ``repeat`` rounds, the functions interleaved.

    Interleaved, so that a burst of load on the shared machine falls on every
    contestant alike rather than on whichever ran during it; each call starts
    after :data:`SETTLE` seconds, so that no contestant runs in another's wake.
    """
    for f in fs:
        f()
    best = [np.inf] * len(fs)
    for _ in range(repeat):
        for i, f in enumerate(fs):
            time.sleep(SETTLE)
            t = time.perf_counter()
            f()
            best[i] = min(best[i], time.perf_counter() - t)
    return best


def _problem(n: int, steps: int, parallel: bool | None = None):
    from adjointdoc.adjoint import ReducedFunctional
    from adjointdoc.grid import Grid
    from adjointdoc.objectives import TerminalPotential
    from adjointdoc.transport import Discretization, TransportProblem

    g = Grid(n, n, 90.0, 90.0)
    X, Y = g.mesh()
    disc = Discretization("donor", stepper="euler", parallel=parallel)
    umax = 6.0
    Dt = disc.cfl * disc.limit / (umax * (1 / g.dx + 1 / g.dy)) * (1 - 1e-9)
    p = TransportProblem(g, Dt, steps, umax, discretization=disc)
    assert p.substeps == 1
    pot = ((X - 60.0) ** 2 + (Y - 30.0) ** 2) / 1000.0
    phi0 = g.gaussian((40.0, 45.0), 150.0)
    rng = np.random.default_rng(0)
    u = rng.uniform(-0.5, 0.5, p.control_shape) * umax
    return p, ReducedFunctional(p, phi0, TerminalPotential(pot)), phi0, pot, u


def jax_gradient(p, phi0, pot, u):
    """``dJ/du`` by ``jax.grad`` through a ``lax.scan`` of the donor step, and the jitted call."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    g = p.grid
    cx, cy = p.dt / g.dx, p.dt / g.dy
    phi0_j, pot_j = jnp.asarray(phi0), jnp.asarray(pot)

    def step(phi, uk):
        # interior face velocities: the average of the two cells (walls carry no flux)
        ax = 0.5 * (uk[0, :, :-1] + uk[0, :, 1:])
        ay = 0.5 * (uk[1, :-1, :] + uk[1, 1:, :])
        fx = jnp.maximum(ax, 0.0) * phi[:, :-1] + jnp.minimum(ax, 0.0) * phi[:, 1:]
        fy = jnp.maximum(ay, 0.0) * phi[:-1, :] + jnp.minimum(ay, 0.0) * phi[1:, :]
        fx = jnp.pad(fx, ((0, 0), (1, 1)))
        fy = jnp.pad(fy, ((1, 1), (0, 0)))
        return phi - cx * (fx[:, 1:] - fx[:, :-1]) - cy * (fy[1:, :] - fy[:-1, :]), None

    def J(uu):
        phiT, _ = jax.lax.scan(step, phi0_j, uu)
        return g.cell_area * jnp.sum(phiT * pot_j)

    grad = jax.jit(jax.grad(J))
    uj = jnp.asarray(u)

    def run():
        return grad(uj).block_until_ready()

    return np.asarray(run()), run


def measure(n: int = 256, steps: int = 100, repeat: int = 7) -> dict:
    """Seconds per gradient for Numba and JAX, their ratio and the derivatives' difference.

    ``numba_over_jax_gradient`` uses the faster of Numba's threaded and serial
    runs (on a loaded 2-core machine the threads can lose); both are reported.
    """
    try:
        import jax  # noqa: F401
    except ImportError:
        return {"skipped": "JAX is not installed; pip install -e .[bench] to run the comparison"}
    p, J, phi0, pot, u = _problem(n, steps)

    def numba_grad():
        J._cache_u = None
        return J.value_and_derivative(u)[1]

    J1 = _problem(n, steps, parallel=False)[1]  # one thread, for the record

    def numba_serial_grad():
        J1._cache_u = None
        return J1.value_and_derivative(u)[1]

    d_numba = numba_grad()
    d_jax, run = jax_gradient(p, phi0, pot, u)
    diff = float(np.max(np.abs(d_jax - d_numba)) / np.max(np.abs(d_numba)))
    t_numba, t_serial, t_jax = _best([numba_grad, numba_serial_grad, run], repeat)
    return {"grid": f"{n}x{n}", "steps": steps, "threaded": p.parallel,
            "numba_gradient_s": t_numba, "numba_serial_gradient_s": t_serial,
            "jax_gradient_s": t_jax, "numba_over_jax_gradient": t_jax / min(t_numba, t_serial),
            "numba_threaded_over_jax_gradient": t_jax / t_numba,
            "numba_serial_over_jax_gradient": t_jax / t_serial, "max_rel_diff": diff}


def measure_fresh(n: int = 256, steps: int = 100, omp_wait_policy: str | None = None,
                  timeout: float = 900) -> dict:
    """:func:`measure` in a fresh interpreter, with the OpenMP wait policy a user has.

    Under ``benchmarks/run.py``'s passive waiting the threaded Numba gradient
    pays a thread wake-up per parallel region (measured: 0.083 against 0.051 s),
    so the race runs with the OpenMP layer's default policy
    (``omp_wait_policy=None``) or the one given (see ``benchmarks/fresh.py``).
    """
    from fresh import run_json

    return run_json([__file__, "--n", str(n), "--steps", str(steps)], omp_wait_policy, timeout)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--steps", type=int, default=100)
    a = ap.parse_args()
    from fresh import emit

    emit(measure(a.n, a.steps))
