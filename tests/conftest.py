"""Shared fixtures and helpers for the test-suite."""

from __future__ import annotations

import os

import numpy as np
import pytest

# The machine has 2 cores; the threaded kernels are exercised explicitly.
os.environ.setdefault("NUMBA_NUM_THREADS", "2")


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)


def fitted_order(h, err) -> float:
    """Least-squares slope of log(err) against log(h)."""
    return float(np.polyfit(np.log(h), np.log(err), 1)[0])
