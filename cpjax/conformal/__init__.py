"""Conformal prediction regions: scores, the exact quantile, the C table, coverage."""

from cpjax.conformal.aci import (
    ACIResult,
    ACIState,
    aci,
    aci_init,
    aci_regions,
    aci_stream,
    aci_update,
)
from cpjax.conformal.coverage import (
    CoverageReport,
    MeanEstimate,
    RateEstimate,
    coverage_from_scores,
    evaluate_coverage,
)
from cpjax.conformal.joint import JointRegions, cell_mask, fit_normalisers, joint_table
from cpjax.conformal.quantile import (
    InfiniteRegionsWarning,
    InsufficientCalibrationData,
    bonferroni_delta,
    conformal_quantile,
    min_calibration_size,
    order_statistic,
    quantile_index,
)
from cpjax.conformal.scores import SCORES, episode_scores
from cpjax.conformal.table import RegionTable, calibrate, calibration_scores, table_from_scores

__all__ = [
    "ACIResult",
    "ACIState",
    "aci_init",
    "aci_regions",
    "aci_update",
    "JointRegions",
    "aci",
    "aci_stream",
    "cell_mask",
    "fit_normalisers",
    "joint_table",
    "SCORES",
    "CoverageReport",
    "InfiniteRegionsWarning",
    "InsufficientCalibrationData",
    "MeanEstimate",
    "RateEstimate",
    "RegionTable",
    "bonferroni_delta",
    "calibrate",
    "calibration_scores",
    "conformal_quantile",
    "coverage_from_scores",
    "episode_scores",
    "evaluate_coverage",
    "min_calibration_size",
    "order_statistic",
    "quantile_index",
    "table_from_scores",
]
