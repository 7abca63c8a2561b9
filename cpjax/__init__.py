"""cpjax: safe planning among moving agents with conformal prediction, in JAX.

Public API (see README):

* data:        :class:`Trajectories` (container, splits, npz I/O)
* predictors:  :class:`Predictor` protocol, :class:`ConstantVelocity`
* conformal:   :func:`calibrate`, :func:`table_from_scores`, :func:`evaluate_coverage`,
               :func:`quantile_index`, :func:`min_calibration_size`
"""

from cpjax._version import __version__
from cpjax.conformal import (
    CoverageReport,
    RegionTable,
    calibrate,
    calibration_scores,
    coverage_from_scores,
    evaluate_coverage,
    min_calibration_size,
    quantile_index,
    table_from_scores,
)
from cpjax.data import Trajectories
from cpjax.predictors import ConstantVelocity, Predictor

__all__ = [
    "ConstantVelocity",
    "CoverageReport",
    "Predictor",
    "RegionTable",
    "Trajectories",
    "__version__",
    "calibrate",
    "calibration_scores",
    "coverage_from_scores",
    "evaluate_coverage",
    "min_calibration_size",
    "quantile_index",
    "table_from_scores",
]
