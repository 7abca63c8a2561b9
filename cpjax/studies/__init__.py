"""The studies: the paper's scenarios 1 and 2, the δ × H sweep, the shift, adaptive,
planners (scenario 1's and scenario 2's), crowds and dense-crowds studies, and the
regions, coverage and ETH/UCY studies (calibration only), each a frozen config
(:mod:`cpjax.studies.config`) plus hooks on one skeleton
(:class:`~cpjax.studies.base.Study`: config → data → predictor → calibrate → episodes →
report, with the cache of :mod:`cpjax.studies.cache`).

    from cpjax.studies import Scenario1Config, Scenario1Study
    doc = Scenario1Study(Scenario1Config.quick()).run("results/scenario1_quick")

The top layer: nothing below it (planning, episodes, conformal, predictors, data, sim)
imports it. Heavy modules (the episodes, the simulators, training) are imported inside
the hooks, so importing this package stays cheap for the command line.
"""

from cpjax.studies.adaptive import AdaptiveStudy
from cpjax.studies.base import (
    Calibration,
    Context,
    Data,
    Prepared,
    Report,
    ScoredCalibration,
    Study,
    TrainedStudy,
)
from cpjax.studies.cache import PredictorSpec, StudyCache
from cpjax.studies.config import (
    AdaptiveCondition,
    AdaptiveConfig,
    CoverageConfig,
    CrowdsConfig,
    DenseCrowdsConfig,
    EthucyConfig,
    EvaluateConfig,
    PlannerConfig,
    PlannersConfig,
    RegionsConfig,
    Scenario1Config,
    Scenario2Config,
    Scenario2PlannersConfig,
    ShiftConfig,
    ShiftLevel,
    SweepConfig,
)
from cpjax.studies.coverage import CoverageStudy
from cpjax.studies.crowds import CrowdsStudy
from cpjax.studies.dense_crowds import DenseCrowdsStudy
from cpjax.studies.ethucy import EthucyStudy
from cpjax.studies.evaluate import EvaluateStudy
from cpjax.studies.planners import PlannersStudy
from cpjax.studies.regions import RegionsStudy
from cpjax.studies.scenario1 import Scenario1Study
from cpjax.studies.scenario2 import Scenario2Study
from cpjax.studies.scenario2_planners import Scenario2PlannersStudy
from cpjax.studies.shift import ShiftStudy
from cpjax.studies.sweep import SweepStudy

__all__ = [
    "AdaptiveCondition",
    "AdaptiveConfig",
    "AdaptiveStudy",
    "Calibration",
    "Context",
    "CoverageConfig",
    "CoverageStudy",
    "CrowdsConfig",
    "CrowdsStudy",
    "Data",
    "DenseCrowdsConfig",
    "DenseCrowdsStudy",
    "EthucyConfig",
    "EthucyStudy",
    "EvaluateConfig",
    "EvaluateStudy",
    "PlannerConfig",
    "PlannersConfig",
    "PlannersStudy",
    "PredictorSpec",
    "Prepared",
    "RegionsConfig",
    "RegionsStudy",
    "Report",
    "Scenario1Config",
    "Scenario1Study",
    "Scenario2Config",
    "Scenario2PlannersConfig",
    "Scenario2PlannersStudy",
    "Scenario2Study",
    "ScoredCalibration",
    "ShiftConfig",
    "ShiftLevel",
    "ShiftStudy",
    "Study",
    "StudyCache",
    "SweepConfig",
    "SweepStudy",
    "TrainedStudy",
]
