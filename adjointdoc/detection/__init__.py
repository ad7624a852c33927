"""Cooperative track-detection probability P_t (paper eqs. 26-29) and its derivative.

A target appears at a window start ``t_s`` at ``x0`` (uniform in the region A),
moves in a straight line at speed ``V`` and heading ``theta`` and is observed for
``tau`` hours, i.e. over the ``M = tau / Dt`` control intervals ``s .. s+M-1``. A
sensor within ``r`` of the target detects it; a track is detected when at least
``gamma`` distinct sensors detect it.

The detection region of the track is the stadium of half-width ``r`` around the
segment ``x0 + [0, V tau] e_theta``. It is split by the lines perpendicular to
the track at the interval boundaries into ``M`` pieces; piece ``m`` is what the
sensors present during interval ``s + m`` can detect (piece 0 keeps the rear cap
and piece ``M - 1`` the front cap). The paper's coverage factor (28) is

    c(s, x0, theta, V) = sum_m sum_x phi_{s+m}(x) K_{theta,V,m}(x - x0) dA,

where ``K_{theta,V,m}`` is the fraction of each cell (sampled on a jittered
``S x S`` sub-grid) lying in piece ``m``. It counts a sensor that moves with a
target once per piece; the default coverage (``coverage_model="distinct"``)
counts each sensor once, from the density, the sensors' flux across the
target's path and the two end caps (see :mod:`~adjointdoc.detection.sweep` and
``docs/coverage.md``). Both are sums of cross-correlations, evaluated with
zero-padded real FFTs; the derivative is the transposed sum of convolutions
with the same kernel spectra.

Public entry points: :class:`TargetModel`, :func:`coverage`,
:func:`direct_coverage`, :func:`detection_function`, :func:`probability`,
:func:`probability_and_derivative`, :class:`TrackDetectionObjective`,
:func:`evaluate_dataset` (the command line's ``adjointdoc evaluate FILE.nc``) and,
for a map with land (``land=``, True on land), :class:`SeaStarts`,
:func:`start_weights` and :func:`tracks_at_sea`: targets start on water and
their tracks stay at sea.

Modules: :mod:`~adjointdoc.detection.model` (the target law as data),
:mod:`~adjointdoc.detection.kernels` (piece kernels and their spectra, cached
per model and grid), :mod:`~adjointdoc.detection.function` (F),
:mod:`~adjointdoc.detection.sweep` (the one FFT sweep of the coverage, P_t and
its derivative), :mod:`~adjointdoc.detection.land` (the starts whose tracks stay
at sea), :mod:`~adjointdoc.detection.objective` (``-P_t`` for the
adjoint solvers) and :mod:`~adjointdoc.detection.dataset` (stored solutions).
"""

from adjointdoc.detection.dataset import check_target_model, evaluate_dataset
from adjointdoc.detection.function import detection_function
from adjointdoc.detection.kernels import SPECTRA_BYTES, subcell_points
from adjointdoc.detection.land import SeaStarts, start_weights
from adjointdoc.detection.model import TargetModel, tracks_at_sea
from adjointdoc.detection.objective import TrackDetectionObjective
from adjointdoc.detection.sweep import (
    coverage,
    direct_coverage,
    pairs_per_chunk,
    probability,
    probability_and_derivative,
)

__all__ = [
    "TargetModel",
    "coverage",
    "direct_coverage",
    "detection_function",
    "subcell_points",
    "probability",
    "probability_and_derivative",
    "TrackDetectionObjective",
    "evaluate_dataset",
    "check_target_model",
    "SeaStarts",
    "start_weights",
    "tracks_at_sea",
    "SPECTRA_BYTES",
    "pairs_per_chunk",
]
