"""Benchmarks in a fresh interpreter, with the OpenMP wait policy a user has.

``benchmarks/run.py`` sets passive OpenMP waiting for its own in-process figures
(busy-waiting threads of one measurement would take the core of the next). Under
it the threaded kernels pay a thread wake-up per parallel region, so the figures
that stand for what a user gets (the 256^2 J + dJ, the race against JAX) run in a
child process with the layer's default policy, or with the one asked for. The
child reports the policy it saw.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys


def failure(res: subprocess.CompletedProcess) -> str:
    """The last line a failed child wrote to stderr, or its exit code."""
    lines = res.stderr.strip().splitlines() if res.stderr else []
    return lines[-1] if lines else f"exit {res.returncode}"


def run_json(cmd: list[str], omp_wait_policy: str | None = None, timeout: float = 1800) -> dict:
    """Run ``python cmd...`` in a fresh interpreter and return the JSON it prints.

    ``omp_wait_policy=None`` gives the child the OpenMP layer's default policy
    (``OMP_WAIT_POLICY`` removed from its environment), otherwise the one given.
    A failed child gives ``{"error": ...}``.
    """
    env = dict(os.environ)
    env.pop("OMP_WAIT_POLICY", None)
    if omp_wait_policy is not None:
        env["OMP_WAIT_POLICY"] = omp_wait_policy
    res = subprocess.run([sys.executable, *cmd], capture_output=True, text=True,
                         timeout=timeout, env=env)
    if res.returncode != 0:
        return {"error": failure(res)}
    return json.loads(res.stdout)


def emit(result: dict) -> None:
    """Print a child's result as JSON, with the OpenMP wait policy it ran under."""
    print(json.dumps({**result, "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY",
                                                                   "default")}, indent=1))
