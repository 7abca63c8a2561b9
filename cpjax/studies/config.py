"""The studies' settings: one frozen dataclass per study, validated on construction.

Each study (:mod:`cpjax.studies`) is one of these configs plus its hooks; every run writes
its effective config as ``config.toml`` (:mod:`cpjax.configfile`), which ``--config``
reads back into the same class. Importing it brings in no solver, simulator or training
code, so the command line reads its defaults from this module (``cpjax evaluate``'s
planner, the sweep's δ and H lists) instead of copying them.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar, Literal, get_args

from cpjax.bodies import SAFETY_DISTANCE
from cpjax.data.crowds import CrowdProtocol
from cpjax.planning.config import MPCConfig
from cpjax.types import MODES
from cpjax.types import PLANNERS as PLANNER_NAMES
from cpjax.validate import check_choice, check_int, check_probability, check_real, check_seed

#: The studies' planner: the paper's MPC at the bodies' safety distance ε with an L1 slack
#: on the region constraints (penalty ρ = 1e4). A re-prediction can put p_{t+1}, which
#: u_t cannot move, inside a region, so hard regions lose recursive feasibility in the
#: closed loop; solves that use slack are counted in the metrics and make a verdict
#: CERTIFIED at best. It is the fast planner of issue #16 (MPCConfig.realtime: real-time
#: iterations, the shared cold start, the exact-penalty rule for the goal, second-order
#: corrections; docs/benchmarks.md measures it against the converged SQP and Ipopt). Each
#: study changes what its scenario needs.
SOFT_REGION_PLANNER = MPCConfig.realtime(eps=SAFETY_DISTANCE, slack=True, rho=1e4)

#: the QP backends and the studies' predictors (a config file's value must be one of them)
Solver = Literal["piqp", "osqp", "condensed", "condensed_ipm"]
PredictorName = Literal["social_lstm", "lstm", "cv"]


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Which planner a study's episodes run (``[planner]`` in a config file).

    Attributes:
      name: "sqp" (cpjax's SQP, the default), "ipopt" (the CasADi + Ipopt reference),
        "sampling" (a sampling-based MPC), "cbf" (a CBF safety filter), or
        ``module:object``: one's own planner (an instance, a class taking the study's
        MPCConfig, or a function of the step; :mod:`cpjax.episodes.planners`). Each is
        built for the study's ``mpc`` (its robot, bounds, ε and goal).
    """

    name: str = "sqp"

    def __post_init__(self):
        if self.name not in PLANNER_NAMES and ":" not in self.name:
            raise ValueError(
                f"planner name must be one of {', '.join(PLANNER_NAMES)} or module:object; got "
                f"{self.name!r}."
            )

    def build(self, mpc: MPCConfig) -> Any:  # the MPCConfig (the SQP) or a Planner
        """The planner for ``mpc``: the MPCConfig itself for the SQP (the runner's
        default, with the study's solver and threads), else the named planner."""
        if self.name == "sqp":
            return mpc
        from cpjax.episodes.planners import make_planner

        return make_planner(self.name, mpc)


@dataclasses.dataclass(frozen=True)
class Scenario1Config:
    """Settings of the scenario-1 reproduction (defaults: the paper's full run).

    Attributes:
      recordings, split: ORCA recordings and the train/cal/test split sizes.
      predictor: "social_lstm", "lstm" or "cv" (constant velocity, no training).
      epochs: training epochs (early stopping on a validation part of the train split).
      delta, T: failure probability and mission length (δ̄ = δ/T per region).
      x0, goal: robot start state (x, y, θ, v) and goal position.
      mpc: the planner (:data:`SOFT_REGION_PLANNER`: ε = SAFETY_DISTANCE, 0.5 m, slack on
        the regions). Cold solves (the open loop, the closed loop's first step) get up to
        80 SQP iterations (from rest they need ~50 to converge; at 30 two thirds stopped
        early, 5 % costlier), warm re-solves 8.
      solver: QP backend: "condensed" (the batch planner of issue #26: condensed QPs in
        DAQP, the SQP batched on arrays), "piqp" (sparse, one SQP generator per episode,
        the planner before #26) or "osqp". workers: QP threads (they overlap OSQP
        solves; PIQP holds the GIL). processes: worker processes the batch is split over.
      seed: data, split and training seed. figure_episode: the test episode drawn in
        Fig. 3 and the GIF.
      paper_eps0: also run both controllers at the paper's ε = 0, for the cost
        comparison with the paper only (violations cannot be measured there).
      planner: which planner runs the episodes (:class:`PlannerConfig`; the SQP).
    """

    recordings: int = 4500
    split: tuple[int, int, int] = (2000, 2000, 500)
    predictor: PredictorName = "social_lstm"
    epochs: int = 30
    delta: float = 0.05
    T: int = 20
    x0: tuple[float, float, float, float] = (-5.0, 0.0, 0.0, 0.0)
    goal: tuple[float, float] = (5.0, 0.0)
    mpc: MPCConfig = dataclasses.replace(SOFT_REGION_PLANNER, max_iter=80, max_iter_warm=8)
    solver: Solver = "condensed"
    workers: int = 1
    processes: int = 2
    seed: int = 0
    figure_episode: int = 0
    paper_eps0: bool = True
    planner: PlannerConfig = PlannerConfig()

    @classmethod
    def quick(cls) -> Scenario1Config:
        """A reduced run (< 5 minutes on 2 CPU cores): 1200 recordings split 400/600/200,
        a plain LSTM trained for 6 epochs. K = 600 calibration recordings still give
        finite regions (p = ⌈601 · 0.9975⌉ = 600 ≤ K)."""
        return cls(recordings=1200, split=(400, 600, 200), predictor="lstm", epochs=6)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["mpc"] = self.mpc.to_dict()
        if self.planner == PlannerConfig():
            # the default planner is left out: the ids (cache keys, study cells) of runs
            # from before the planner protocol stay theirs, so committed studies resume
            del d["planner"]
        return d

    @classmethod
    def make(cls, quick: bool = False, test_episodes: int | None = None) -> Scenario1Config:
        """The full or quick run, optionally with another number of test episodes (more
        recordings are simulated when the split needs them)."""
        cfg = cls.quick() if quick else cls()
        return cls.with_test_episodes(cfg, test_episodes) if test_episodes else cfg

    @staticmethod
    def with_test_episodes(cfg: Scenario1Config, test_episodes: int) -> Scenario1Config:
        """``cfg`` with another number of test episodes (more recordings are simulated
        when the split needs them)."""
        s = cfg.split
        return dataclasses.replace(
            cfg,
            split=(s[0], s[1], test_episodes),
            recordings=max(cfg.recordings, s[0] + s[1] + test_episodes),
        )


@dataclasses.dataclass(frozen=True)
class Scenario2Config:
    """Settings of the scenario-2 reproduction (defaults: the paper's sizes).

    Attributes:
      recordings, split: intersection scenes and the train/cal/test split sizes.
      recordings_path: the user's own CSV/npz recordings instead of the simulator.
      epochs: LSTM training epochs. delta, T_cal, H: failure probability, calibration
        length (δ̄ = δ/T_cal) and horizon.
      mission_steps, dt: the mission (60 steps of Δ = 0.5 s).
      x0, goal: the car's start state (x, y, θ, v) and goal.
      mpc: the planner (:data:`SOFT_REGION_PLANNER` at Δ = 1/2 s, ε = 1 m, the car's
        bounds and workspace, the goal distance in the cost).
      solver, processes, seed, figure_episode: as in :class:`Scenario1Config`.
    """

    recordings: int = 2600
    split: tuple[int, int, int] = (1000, 1500, 100)
    recordings_path: str | None = None
    epochs: int = 20
    delta: float = 0.05
    T_cal: int = 30
    H: int = 10
    mission_steps: int = 60
    dt: float = 0.5
    x0: tuple[float, float, float, float] = (3.0, -30.0, math.pi / 2, 4.0)
    goal: tuple[float, float] = (3.0, 40.0)
    mpc: MPCConfig = dataclasses.replace(
        SOFT_REGION_PLANNER,
        dt=0.5,
        eps=1.0,
        phi_max=0.5,
        a_max=3.0,
        v_max=10.0,
        box=(-45.0, 45.0, -45.0, 45.0),
        goal_mode="cost",
        w_goal=5.0,
        r_goal=2.0,
        max_iter=80,
        max_iter_warm=8,
        # the fast planner of issue #16, as scenario 1 (issue #25): with continuous-time
        # safety its per-episode cost is the converged planner's (median ratio 1.0003 on
        # the 100 test episodes, mean 1.064, cpjax reproduce scenario2-planners); before,
        # with the sample-time rows, it raised the mean cost 364.1 → 420.9
    )
    solver: Solver = "condensed"
    processes: int = 2
    seed: int = 0
    figure_episode: int = 0

    def __post_init__(self):
        n = "Scenario2Config."
        check_int(n + "recordings", self.recordings, 1)
        if len(self.split) != 3:
            raise ValueError(f"{n}split must be (train, cal, test) counts; got {self.split!r}.")
        for name, c in zip(("train", "cal", "test"), self.split, strict=True):
            check_int(f"{n}split[{name}]", c, 1)
        if self.recordings_path is None and sum(self.split) > self.recordings:
            raise ValueError(
                f"{n}split {tuple(self.split)} needs {sum(self.split)} recordings; "
                f"recordings={self.recordings}."
            )
        check_int(n + "epochs", self.epochs, 1)
        check_probability(n + "delta", self.delta)
        check_int(n + "T_cal", self.T_cal, 1)
        check_int(n + "H", self.H, 1)
        check_int(n + "mission_steps", self.mission_steps, 1)
        check_real(n + "dt", self.dt, 0.0, lo_open=True)
        for name, v, size in (("x0", self.x0, 4), ("goal", self.goal, 2)):
            if len(v) != size:
                raise ValueError(f"{n}{name} must have {size} numbers; got {v!r}.")
            for i, x in enumerate(v):
                check_real(f"{n}{name}[{i}]", x)
        check_choice(n + "solver", self.solver, get_args(Solver))
        check_int(n + "processes", self.processes, 1)
        check_seed(n + "seed", self.seed)
        check_int(n + "figure_episode", self.figure_episode, 0, self.split[2] - 1)

    @classmethod
    def quick(cls) -> Scenario2Config:
        """< 5 minutes: 840 scenes split 200/600/40 (K = 600 ≥ 599, the smallest K with
        finite regions at δ/30 = 0.00167), the LSTM trained 4 epochs."""
        return cls(recordings=840, split=(200, 600, 40), epochs=4)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["mpc"] = self.mpc.to_dict()
        return d


@dataclasses.dataclass(frozen=True)
class Scenario2PlannersConfig:
    """Scenario 2's planners compared (:mod:`cpjax.studies.scenario2_planners`): the
    converged SQP (every step solved from rest, the study's planner until issue #25)
    against ``MPCConfig.realtime``'s real-time iterations and shared cold start, both
    with the base's continuous-time safety, on the same test episodes, predictions and
    mission table (defaults: ``results/bench/scenario2_planners.json``).

    Attributes:
      base: scenario 2 (data, predictor, table, the car's MPCConfig; its ``rti`` and
        ``shared_cold_start`` are what the two planners set).
    """

    base: Scenario2Config = Scenario2Config()

    @property
    def seed(self) -> int:
        return self.base.seed

    @classmethod
    def quick(cls) -> Scenario2PlannersConfig:
        """Scenario 2's quick data and predictor (40 test episodes)."""
        return cls(base=Scenario2Config.quick())

    def to_dict(self) -> dict[str, Any]:
        return {"base": self.base.to_dict()}


@dataclasses.dataclass(frozen=True)
class DenseCrowdsConfig:
    """Dense crowds (:mod:`cpjax.studies.dense_crowds`): scenario 1's closed loop among
    more ORCA pedestrians, the constant-velocity predictor calibrated per density on
    recordings of that density, the studies' planner and its sample-time ablation
    (defaults: the script's; the committed ``results/bench/dense_crowds.json`` is the
    run at ``densities = (12,)``).

    Attributes:
      densities: pedestrians per scene, one set of recordings and one table each.
      episodes: test episodes per density. calibration: calibration recordings per
        density (``calibration + episodes`` simulated with ``seed``, split with it).
      delta, T, x0, goal, mpc, solver, processes: scenario 1's (:class:`Scenario1Config`);
        the ablation is ``mpc`` with ``safety = "samples"``.
      slack_check_limit: slack episodes per run that the reference Ipopt (hard regions)
        checks for a slack-free plan.
      seed: the recordings' and the split's seed.
    """

    densities: tuple[int, ...] = (3, 6, 12)
    episodes: int = 100
    calibration: int = 600
    delta: float = Scenario1Config.delta
    T: int = Scenario1Config.T
    x0: tuple[float, float, float, float] = Scenario1Config.x0
    goal: tuple[float, float] = Scenario1Config.goal
    mpc: MPCConfig = Scenario1Config.mpc
    solver: Solver = Scenario1Config.solver
    processes: int = Scenario1Config.processes
    slack_check_limit: int = 30
    seed: int = 7

    def __post_init__(self):
        n = "DenseCrowdsConfig."
        if not self.densities:
            raise ValueError(f"{n}densities is empty; name pedestrians per scene, e.g. (3, 6, 12).")
        for d in self.densities:
            check_int(n + "densities[...]", d, 1)
        if len(set(self.densities)) != len(self.densities):
            raise ValueError(f"{n}densities names one twice; got {tuple(self.densities)}.")
        check_int(n + "episodes", self.episodes, 1)
        check_int(n + "calibration", self.calibration, 1)
        check_probability(n + "delta", self.delta)
        check_int(n + "T", self.T, 1)
        for name, v, size in (("x0", self.x0, 4), ("goal", self.goal, 2)):
            if len(v) != size:
                raise ValueError(f"{n}{name} must have {size} numbers; got {v!r}.")
            for i, x in enumerate(v):
                check_real(f"{n}{name}[{i}]", x)
        check_choice(n + "solver", self.solver, get_args(Solver))
        check_int(n + "processes", self.processes, 1)
        check_int(n + "slack_check_limit", self.slack_check_limit, 0)
        check_seed(n + "seed", self.seed)

    @classmethod
    def quick(cls) -> DenseCrowdsConfig:
        """20 test episodes at 3 and 12 pedestrians."""
        return cls(densities=(3, 12), episodes=20)

    def to_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "mpc": self.mpc.to_dict()}


#: the quick sweep's δ list (see SweepConfig.quick)
QUICK_DELTAS = (0.05, 0.1, 0.2)


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """A δ × H sweep: the scenario-1 study it runs on, and its grid (every δ in (0, 1),
    every H ≥ 1). Written as config.toml beside the sweep's results."""

    scenario: Scenario1Config = Scenario1Config()
    deltas: tuple[float, ...] = (0.01, 0.05, 0.1, 0.2)
    horizons: tuple[int, ...] = (5, 10, 20)
    #: the horizons (of ``horizons``; others are ignored) at which every δ and mode is run
    #: again with the paper's sample-time planner (the ablation of continuous-time
    #: safety; empty: none)
    ablation_horizons: tuple[int, ...] = (20,)

    def __post_init__(self):
        for d in self.deltas:
            if not 0 < d < 1:
                raise ValueError(f"SweepConfig.deltas: every δ must be in (0, 1); got {d}.")
        T = self.scenario.T
        for H in self.horizons:
            if isinstance(H, bool) or int(H) != H or not 1 <= H <= T:
                raise ValueError(
                    f"SweepConfig.horizons: every H must be an integer in 1..T={T} (the "
                    f"scenario's mission: the planner looks at most T steps ahead); got {H}."
                )
        if not self.deltas or not self.horizons:
            raise ValueError("SweepConfig needs at least one δ and one H.")

    @classmethod
    def quick(cls) -> SweepConfig:
        """The sweep on scenario 1's quick data: its K = 600 calibration recordings give
        finite regions for δ ≥ 0.05 at T = 20 (δ = 0.01 needs p = 601 > K)."""
        return cls(scenario=Scenario1Config.quick(), deltas=QUICK_DELTAS)

    def to_dict(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario.to_dict(),
            "deltas": list(self.deltas),
            "horizons": list(self.horizons),
            "ablation_horizons": list(self.ablation_horizons),
        }


@dataclasses.dataclass(frozen=True)
class ShiftLevel:
    """One test distribution of the shift study.

    Attributes:
      name: the row label. speed: factor on the pedestrians' preferred and maximum speed.
      num_agents: pedestrians per scene (None: as in calibration).
    """

    name: str
    speed: float = 1.0
    num_agents: int | None = None

    def __post_init__(self):
        if not (math.isfinite(self.speed) and self.speed > 0):
            raise ValueError(f"ShiftLevel.speed must be a positive factor; got {self.speed}.")
        if self.num_agents is not None and self.num_agents < 1:
            raise ValueError(f"ShiftLevel.num_agents must be >= 1; got {self.num_agents}.")


LEVELS = (
    ShiftLevel("speed ×1.0 (exchangeable)", 1.0),
    ShiftLevel("speed ×1.25", 1.25),
    ShiftLevel("speed ×1.5", 1.5),
    ShiftLevel("6 pedestrians", 1.0, 6),
)


@dataclasses.dataclass(frozen=True)
class ShiftConfig:
    """Settings of the shift study.

    Attributes:
      base: the scenario-1 configuration that gives the calibration data, the table and
        the planner (its test split is not used). The predictor defaults to constant
        velocity: the study is about the regions, and CV ties the plain LSTM on these
        scenes (docs/predictors.md); pass ``base.predictor = "social_lstm"`` for the
        paper's predictor.
      levels: the test distributions. test_episodes: episodes per level. test_seed: the
        seed of every level's test scenes (≠ the calibration data's seed).
      ablations: also run the closed loop with ε = 0 in the planner and with C = 0.
      planners: more planners (names as :class:`PlannerConfig` takes them) whose closed
        loop runs at every level beside the base planner's, on the same scenes, table and
        ε, each paired against it (issue #27); their cells leave the other cells' ids
        unchanged, so a study adds them to its resumed cells.
    """

    base: Scenario1Config = Scenario1Config(predictor="cv")
    levels: tuple[ShiftLevel, ...] = LEVELS
    test_episodes: int = 500
    test_seed: int = 1
    ablations: bool = True
    planners: tuple[str, ...] = ()

    def __post_init__(self):
        if self.test_episodes < 1:
            raise ValueError(f"test_episodes must be >= 1; got {self.test_episodes}.")
        if self.test_seed < 0 or self.test_seed == self.base.seed:
            raise ValueError(
                f"test_seed must be >= 0 and differ from the calibration seed "
                f"{self.base.seed}; got {self.test_seed}."
            )
        if len({lv.name for lv in self.levels}) != len(self.levels) or not self.levels:
            raise ValueError("levels must be non-empty with distinct names.")
        for name in self.planners:
            PlannerConfig(name)  # names a known planner, or says which are
        if len(set(self.planners)) != len(self.planners) or self.base.planner.name in self.planners:
            raise ValueError(
                f"ShiftConfig.planners must be distinct and differ from the base planner "
                f"{self.base.planner.name!r}; got {self.planners}."
            )

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["base"] = self.base.to_dict()
        d["planners"] = list(self.planners)
        return d

    @classmethod
    def quick(cls) -> ShiftConfig:
        """A reduced run: the quick scenario-1 split and 100 episodes per level."""
        base = dataclasses.replace(Scenario1Config.quick(), predictor="cv")
        return cls(base=base, test_episodes=100)


@dataclasses.dataclass(frozen=True)
class EvaluateConfig:
    """``cpjax evaluate``'s study (:class:`~cpjax.studies.evaluate.EvaluateStudy`):
    calibrate on the user's recordings, then run the controllers on the user's test
    recordings. The command line reads its defaults from here and fills in the rest.

    Attributes:
      predictor: "cv" or a checkpoint directory. delta: failure probability δ.
      mpc: the planner (:data:`SOFT_REGION_PLANNER`; Δ is taken from the test data).
      modes: the controllers ("open", "closed"). solver: QP backend. processes: worker
        processes the batch is split over.
      cal, test: the calibration and test recordings (.npz; one test episode per
        recording). T: mission steps; H: the horizon (None: T).
      x0: the robot's start (x, y, θ, v); goal: its goal (x, y). The study needs cal,
        test, T, x0 and goal (the command line requires them; None is only the
        parser's default).
    """

    predictor: str = "cv"
    delta: float = 0.05
    mpc: MPCConfig = SOFT_REGION_PLANNER
    modes: tuple[str, ...] = ("open", "closed")
    solver: Solver = "condensed"
    processes: int = 1
    cal: str | None = None
    test: str | None = None
    T: int | None = None
    H: int | None = None
    x0: tuple[float, ...] | None = None
    goal: tuple[float, ...] | None = None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class AdaptiveCondition:
    """One test condition of the adaptive study.

    Attributes:
      name: the column label. speed: factor on the pedestrians' preferred and maximum
        speed (1: exchangeable with calibration). reactive: the pedestrians see the robot
        and avoid it (cpjax.sim.reactive), and the predictor is called each step.
    """

    name: str
    speed: float = 1.0
    reactive: bool = False

    def __post_init__(self):
        ShiftLevel(self.name, self.speed)  # the same checks

    def level(self) -> ShiftLevel:
        """The test scenes' distribution (the shift study's level of this speed)."""
        return ShiftLevel(self.name, self.speed)


CONDITIONS = (
    AdaptiveCondition("exchangeable"),
    AdaptiveCondition("speed ×1.25", 1.25),
    AdaptiveCondition("speed ×1.5", 1.5),
    AdaptiveCondition("reactive", 1.0, reactive=True),
)
#: the adaptive study's rows: region policies, and the Bonferroni table planned with the
#: paper's sample-time planner (the ablation of continuous-time safety)
POLICIES = ("bonferroni", "joint_lp", "aci", "constant", "bonferroni_samples")


@dataclasses.dataclass(frozen=True)
class AdaptiveConfig:
    """Settings of the adaptive study: region policies × test conditions, each cell the
    closed loop on ``test_episodes`` fresh scenes.

    Attributes:
      base: scenario 1 (calibration data, predictor, δ, T, the planner).
      conditions: the columns. policies: the rows, region policies (metrics.json keys
        each cell by ``policy``, the planner by ``planner``; the field was called
        ``planners``, see :attr:`RENAMED`), any of :data:`POLICIES`:
        "bonferroni" (Theorem 1's table), "joint_lp" (a joint table with the LP
        normaliser fitted on half the calibration recordings, the other half
        calibrating), "aci" (ACP-MPC: per-episode, per-horizon ACI from the Bonferroni
        table's scores and target δ/T, step ``gamma``, capped at ``aci_max_radius`` × the
        table's largest radius so an infinite region does not end planning), "constant"
        (one radius, the Bonferroni table's mean planned radius).
      test_episodes, test_seed: scenes per condition and their seed (as the shift
        study's levels; ≠ the calibration seed).
      gamma: ACI's step size. aci_max_radius: the cap, a factor on the table's max.
    """

    base: Scenario1Config = Scenario1Config()
    conditions: tuple[AdaptiveCondition, ...] = CONDITIONS
    policies: tuple[str, ...] = POLICIES
    test_episodes: int = 500
    test_seed: int = 1
    gamma: float = 0.005
    aci_max_radius: float = 1.0

    def __post_init__(self):
        check_int("AdaptiveConfig.test_episodes", self.test_episodes, 1)
        check_seed("AdaptiveConfig.test_seed", self.test_seed)
        if self.test_seed == self.base.seed:
            raise ValueError(
                f"AdaptiveConfig.test_seed must differ from the calibration seed "
                f"{self.base.seed}; got {self.test_seed}."
            )
        for p in self.policies:
            check_choice("AdaptiveConfig.policies", p, POLICIES)
        if not self.policies or len(set(self.policies)) != len(self.policies):
            raise ValueError("AdaptiveConfig.policies must be non-empty and distinct.")
        names = [c.name for c in self.conditions]
        if not names or len(set(names)) != len(names):
            raise ValueError("AdaptiveConfig.conditions must be non-empty with distinct names.")
        check_real("AdaptiveConfig.gamma", self.gamma, 0.0)
        check_real("AdaptiveConfig.aci_max_radius", self.aci_max_radius, 0.0, lo_open=True)

    @property
    def seed(self) -> int:
        return self.base.seed

    def shift(self) -> ShiftConfig:
        """The shift study's config that draws the same test scenes."""
        return ShiftConfig(
            base=self.base,
            levels=tuple(c.level() for c in self.conditions),
            test_episodes=self.test_episodes,
            test_seed=self.test_seed,
        )

    #: the fields' historical names (historical → current name): a config file that
    #: says ``planners`` still loads (:func:`cpjax.configfile.from_dict`), and a cell id
    #: hashes the config under the historical names (:meth:`id_dict`), so the cells of
    #: results/adaptive keep their ids and resume
    RENAMED: ClassVar[dict[str, str]] = {"planners": "policies"}

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["base"] = self.base.to_dict()
        return d

    def id_dict(self) -> dict[str, Any]:
        """:meth:`to_dict` under the fields' historical names (:attr:`RENAMED`), in the
        same order: what a cell id hashes."""
        back = {new: old for old, new in self.RENAMED.items()}
        return {back.get(k, k): v for k, v in self.to_dict().items()}

    @classmethod
    def quick(cls) -> AdaptiveConfig:
        """A reduced run: the quick scenario-1 split and predictor, 100 scenes each."""
        return cls(base=Scenario1Config.quick(), test_episodes=100)


@dataclasses.dataclass(frozen=True)
class PlannersConfig:
    """The planner comparison (:mod:`cpjax.studies.planners`): every planner on scenario
    1's episodes, tables and ε.

    Attributes:
      base: scenario 1 (data, predictor, δ, T, the robot's MPCConfig).
      planners: the planners compared (names of :class:`PlannerConfig`); the first is
        the reference of the paired tests.
      modes: the controllers ("closed", "open").
      test_episodes: test episodes (the split's third part).
    """

    base: Scenario1Config = Scenario1Config()
    planners: tuple[str, ...] = PLANNER_NAMES
    modes: tuple[str, ...] = ("closed", "open")
    test_episodes: int = 500

    def __post_init__(self):
        if not self.planners:
            raise ValueError("planners must name at least one planner.")
        for p in self.planners:
            PlannerConfig(p)  # checks the name
        for m in self.modes:
            check_choice("modes", m, MODES)
        check_int("test_episodes", self.test_episodes, 1)

    @classmethod
    def quick(cls) -> PlannersConfig:
        """Scenario 1's quick data and predictor, 100 test episodes."""
        return cls(base=Scenario1Config.quick(), test_episodes=100)

    @property
    def scenario(self) -> Scenario1Config:
        return Scenario1Config.with_test_episodes(self.base, self.test_episodes)

    def to_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "base": self.base.to_dict()}


#: the crowds study's region policies (:mod:`cpjax.studies.crowds`)
CROWD_POLICIES = ("bonferroni", "joint", "aci", "egocentric", "controller")
#: the scenes of the peers' protocol (cpjax.data.crowds.SCENE_TASKS)
CROWD_SCENES = ("eth", "hotel", "zara1")


#: the crowds study's predictors: the cached forecasts, constant velocity, and the two
#: LSTMs it trains on the ETH/UCY scenes that are none of its scenes
CROWD_PREDICTORS = ("trajectron++", "cv", "lstm", "social_lstm")


@dataclasses.dataclass(frozen=True)
class CrowdLSTMConfig:
    """How the crowds study trains its LSTM predictors (``predictor = "lstm"`` or
    ``"social_lstm"``; ``[lstm]`` in a config file). The defaults are the ETH/UCY
    study's (:class:`EthucyConfig`): its windows, sizes and training.

    The model is trained on windows of the crowd runs' history (8 observed steps, the
    forecasts' histories, :data:`cpjax.data.crowds.HISTORY`) plus the protocol's horizon,
    at the protocol's step (the raw scenes resampled to ``protocol.dt`` if it is not
    their 0.4 s), cut from the train parts of the ETH/UCY scenes that are none of the
    study's scenes or calibration scenes (:func:`cpjax.data.ethucy.scene_split`:
    calibration and test scenes are never training scenes), with early stopping on the
    val parts of the same scenes. It predicts from the same 8-step window at every step
    (:mod:`cpjax.predictors.windowed`).

    Attributes:
      scenes: the ETH/UCY scene files (stems, e.g. "crowds_zara02") to train on; empty:
        every scene of the folder that is none of the study's scenes or calibration
        scenes (crowds_zara02, crowds_zara03, students001, students003 and uni_examples
        for the default scenes). Naming a study scene's file is refused.
      agents: pedestrians per training window (the focal one and its nearest
        neighbours, :func:`cpjax.data.ethucy.windows`).
      stride: the windows' stride in the train and val parts.
      max_train, max_val: train and val windows kept (a seeded subset when there are
        more).
      epochs, patience: training epochs and early-stopping patience (on the val windows).
      hidden: the LSTM's hidden features (the paper's 128).
      seed: the subsets' and the training's seed.
    """

    scenes: tuple[str, ...] = ()
    agents: int = 3
    stride: int = 2
    max_train: int = 3000
    max_val: int = 600
    epochs: int = 4
    patience: int = 3
    hidden: int = 128
    seed: int = 0

    def __post_init__(self):
        n = "CrowdsConfig.lstm."
        if isinstance(self.scenes, list):
            object.__setattr__(self, "scenes", tuple(self.scenes))
        check_int(n + "agents", self.agents, 1)
        check_int(n + "stride", self.stride, 1)
        check_int(n + "max_train", self.max_train, 2)
        check_int(n + "max_val", self.max_val, 1)
        check_int(n + "epochs", self.epochs, 1)
        check_int(n + "patience", self.patience, 1)
        check_int(n + "hidden", self.hidden, 1)
        check_seed(n + "seed", self.seed)


@dataclasses.dataclass(frozen=True)
class CrowdsConfig:
    """The robot among real crowds (:mod:`cpjax.studies.crowds`, issue #28).

    Attributes:
      forecasts: the folder of the cached Trajectron++ forecasts
        (``trajectronpp_forecasts/``, one ``SCENE.npz`` per scene). Required: cpjax never
        assumes where the data live (``--data`` on the command line).
      predictor: "trajectron++" (the cached forecasts), "cv" (cpjax's constant
        velocity on the same replayed tracks, from every observation of its 8-step
        window: the tracks still come from the forecasts files), or "lstm" /
        "social_lstm" (cpjax's LSTMs, trained as ``lstm`` says on the ETH/UCY scenes
        that are none of ``scenes`` and ``calibration_scenes``: calibration and test
        scenes are never training scenes), for the calibration
        scores and the runs alike.
      ethucy: the ETH/UCY folder (with splits.json) the LSTMs train on; required when
        ``predictor`` is one of them (``--ethucy`` on the command line; the study refuses
        to start without it). cpjax never assumes where the data live.
      lstm: how the LSTMs are trained (:class:`CrowdLSTMConfig`).
      scenes: the scenes run (the protocol's nine runs are three per scene).
      calibration_scenes: a scene's table is calibrated on the runs of these scenes
        other than itself (leave one scene out: no test step is ever a calibration step).
      protocol: the peers' settings (step, radii, speed limits, horizon H, 100 steps,
        the 15-step warm-up, the goal tolerance, the start times).
      delta: the failure probability of Theorem 1's table over the T = steps − warmup
        mission steps (δ̄ = δ/T per region).
      policies: region policies run, the first the reference of the paired tests:
        "bonferroni" (Theorem 1's fixed table at δ̄ = δ/T); "joint" (the joint table
        over every (t, κ) cell at δ with LP-optimised normalisers, fitted on a seeded
        half of the calibration runs and calibrated on the other half,
        :func:`~cpjax.conformal.joint.joint_table`); "aci" (ACP-MPC: adaptive conformal
        inference per horizon and run); "egocentric" (ECP-MPC: ACI on the egocentric
        scores at the robot's planned positions); "controller" (conformal decision
        theory: one λ per run scales the radii at t = 0 and follows the miscoverage of
        the revealed predictions). The online three are warmed up on the calibration
        scores at t = 0 (egocentric too: the position scores bound the egocentric ones,
        so it starts on the safe side) and target ``online_delta`` per region.
      online_delta: the per-region target miscoverage of the online policies (None: the
        table's δ̄ = δ/T, the level at which they start at the table's C[0]).
      online_window: the scores each online quantile is taken over (ACI's window, the
        warm-up first; None: all K calibration scores at t = 0). At δ̄ = δ/T it must
        hold ⌈(W+1)(1 − δ̄)⌉ ≤ W scores for a finite radius (W ≥ 1699 at 0.05/85).
      aci_gamma: the step size γ of ACI and egocentric ACI. aci_max_radius: the online
        policies' largest radius (m; None: the table's largest finite radius), so a
        level α ≤ 0 does not make every solve infeasible.
      online_infinite_speed: ACI's and egocentric ACI's κ-step radius where its quantile
        is infinite (α ≤ 0, or too few scores for the level) replaced by
        online_infinite_speed · κΔ (m/s; ECP-MPC's code uses 0.5 m/s, a known bound of
        the score that grows with the horizon; finite quantiles are kept, and
        aci_max_radius still caps every radius). None: the infinite radius goes to
        that cap.
      online_clip: keep ACI's and egocentric ACI's levels α in [0, 1] (ACP-MPC's code
        does; with a finite radius for α ≤ 0 each miss there takes α further below 0,
        and (1 − δ)/δ covered steps to bring it back). False: Gibbs and Candès' update.
      controller_eta: the conformal controller's step size η (λ per unit of loss).
      episodes: the at-scale runs per scene (:func:`~cpjax.data.crowds.random_tasks`;
        0: the protocol runs only). scale_scenes: the scenes run at scale (empty: all of
        ``scenes``). min_distance: their smallest start–goal distance (m);
        max_reach: their largest, as a fraction of what the robot drives in the mission
        at full speed (v_max · Δ · T).
      seed: the at-scale tasks' seed (each scene draws from its own stream).
      chunk: runs aligned, predicted and run together (the memory of one chunk:
        forecasts f32[chunk, S, N, 12, 2]).
      cal_stride: every cal_stride-th start time of a calibration scene is a run.
      mpc: the SQP's settings; :func:`~cpjax.episodes.crowd_runs.crowd_mpc` sets the
        robot (Δ, speed, steering, acceleration, ε, the scene's box) from ``protocol``.
        The studies' soft-region planner without the slack rescue (among crowds the
        rescue's hard re-solves from five starts to convergence at every step that
        needs slack made the nine runs take many minutes), with the goal as a cost
        w_goal ‖p_M − g‖² on the plan's last position. The peers' MPC prices every
        earlier position of the plan too, at weight 1 beside the last one's 10
        (``mpc.w_goal_path = 1``, as results/crowds_peers runs it); the default keeps
        the last position only, as the committed crowd cells were run.
      plan_steps: the SQP's receding horizon (the peers plan 12 steps; None: every plan
        reaches the mission's end, the paper's shrinking horizon, with the goal cost on
        the mission's last position).
      screen_agents: plan each step among only the pedestrians a plan of the robot can
        reach within the region radii (``SQPPlanner(screen=True)``,
        :mod:`cpjax.planning.screen`: the same problem, the far pedestrians' constraints
        cannot bind; every QP shrinks with them). False: every pedestrian of the run in
        every QP, as the results before the option were run.
      solver: the QP backend ("condensed": the batched SQP of issue #26).
      processes: worker processes a chunk's runs are split over.
      box_margin: the workspace box around the scene's tracks and the tasks (m).
      robot: "bicycle" (the paper's robot set to the protocol's limits) or "unicycle"
        (the peers' robot: speed and turn-rate commands, planned and driven as such,
        planning.dynamics.Unicycle).
    """

    forecasts: str = ""
    predictor: Literal["trajectron++", "cv", "lstm", "social_lstm"] = "trajectron++"
    ethucy: str = ""
    lstm: CrowdLSTMConfig = CrowdLSTMConfig()
    scenes: tuple[str, ...] = CROWD_SCENES
    calibration_scenes: tuple[str, ...] = CROWD_SCENES
    protocol: CrowdProtocol = CrowdProtocol()
    delta: float = 0.05
    policies: tuple[str, ...] = CROWD_POLICIES
    online_delta: float | None = None
    online_window: int | None = None
    aci_gamma: float = 0.005
    aci_max_radius: float | None = None
    online_infinite_speed: float | None = None
    online_clip: bool = False
    controller_eta: float = 0.1
    episodes: int = 2000
    scale_scenes: tuple[str, ...] = ()
    min_distance: float = 5.0
    max_reach: float = 0.75
    seed: int = 0
    chunk: int = 100
    cal_stride: int = 1
    mpc: MPCConfig = dataclasses.replace(
        SOFT_REGION_PLANNER,
        max_iter=80,
        max_iter_warm=8,
        slack_rescue=False,
        goal_mode="cost",
        w_goal=10.0,
    )
    plan_steps: int | None = 12
    screen_agents: bool = True
    solver: Solver = "condensed"
    processes: int = 2
    box_margin: float = 2.0
    robot: Literal["bicycle", "unicycle"] = "bicycle"

    def __post_init__(self):
        for name in ("scenes", "calibration_scenes", "scale_scenes", "policies"):
            if isinstance(getattr(self, name), list):  # a list from Python: the frozen tuple
                object.__setattr__(self, name, tuple(getattr(self, name)))
        if not self.scenes:
            raise ValueError("scenes must name at least one scene.")
        check_choice("predictor", self.predictor, CROWD_PREDICTORS)
        check_choice("robot", self.robot, ("bicycle", "unicycle"))
        check_choice("solver", self.solver, get_args(Solver))
        for name in ("scenes", "calibration_scenes", "scale_scenes"):
            for s in getattr(self, name):
                check_choice(name, s, CROWD_SCENES)
        for s in self.scale_scenes:
            if s not in self.scenes:
                raise ValueError(
                    f"scale_scenes names {s!r}, which is not one of scenes {self.scenes}."
                )
        if not self.policies:
            raise ValueError(f"policies must name at least one of {CROWD_POLICIES}.")
        for p in self.policies:
            check_choice("policies", p, CROWD_POLICIES)
        check_probability("delta", self.delta)
        check_real("aci_gamma", self.aci_gamma, 0.0)
        if self.online_delta is not None:
            check_probability("online_delta", self.online_delta)
        if self.online_window is not None:
            check_int("online_window (or None: every calibration score)", self.online_window, 1)
        check_real("controller_eta", self.controller_eta, 0.0, lo_open=True)
        if self.aci_max_radius is not None:
            check_real("aci_max_radius", self.aci_max_radius, 0.0, lo_open=True)
        if self.online_infinite_speed is not None:
            check_real("online_infinite_speed", self.online_infinite_speed, 0.0, lo_open=True)
        if not isinstance(self.online_clip, bool):
            raise ValueError(f"online_clip must be true or false; got {self.online_clip!r}.")
        check_int("episodes", self.episodes, 0)
        check_real("min_distance", self.min_distance, 0.0)
        check_real("max_reach", self.max_reach, 0.0, 1.0, lo_open=True)
        check_seed("seed", self.seed)
        check_int("chunk", self.chunk, 1)
        check_int("cal_stride", self.cal_stride, 1)
        check_int("processes", self.processes, 1)
        check_real("box_margin", self.box_margin, 0.0)
        if self.plan_steps is not None:
            check_int("plan_steps (or None: to the mission's end)", self.plan_steps, 1)

    @property
    def T(self) -> int:
        """The mission steps after the warm-up (the peers' 100 − 15 = 85)."""
        return self.protocol.steps - self.protocol.warmup

    @property
    def H(self) -> int:
        return self.protocol.horizon

    @classmethod
    def quick(cls, forecasts: str = "") -> CrowdsConfig:
        """The nine protocol runs with every policy, no run at scale (about 4 minutes
        on 2 cores: the calibration takes 1.5–2.5 of them, the receding-horizon SQP about
        3 s per protocol run and policy)."""
        return cls(forecasts=forecasts, episodes=0)

    def to_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "mpc": self.mpc.to_dict()}

    @property
    def trains(self) -> bool:
        """Whether the predictor is one of the LSTMs the study trains."""
        return self.predictor in ("lstm", "social_lstm")


@dataclasses.dataclass(frozen=True)
class RegionsConfig:
    """The regions study (:mod:`cpjax.studies.regions`): regions beyond the union bound
    on scenario 1's recordings, and ACI under a distribution shift (defaults: the
    committed ``results/regions``).

    Attributes:
      recordings, split: ORCA recordings and their train/cal/test split (scenario 1's;
        the train part only trains an LSTM predictor, constant velocity leaves it unused).
      predictor, epochs: the predictor; "lstm" and "social_lstm" are trained on the train
        part as scenario 1 trains them (the same checkpoint in the cache).
      delta, T: failure probability and mission length, with H = T.
      joint_fit: calibration recordings the joint regions fit their normalisers σ on; the
        other ``split[1] − joint_fit`` calibrate their quantile q.
      reps: seeded fit/calibration partitions of the calibration recordings, the
        partition ``rep`` drawn with seed ``partition_seed + rep``.
      seed: the recordings' and the split's seed.
      shift_speed: the shifted test pedestrians' preferred and maximum speed, as a factor
        on the calibration data's (1.5: 1.5 m/s instead of 1.0 m/s).
      shift_episodes, shift_seed: the shifted recordings and their seed (≠ ``seed``).
      aci_gamma, aci_window: ACI's step size and window over the shifted episodes.
      ethucy: an ETH/UCY folder (with splits.json): adds its shifted setting, fixed
        regions calibrated on each benchmark's train scenes against ACI over its
        held-out scene ("": none; cpjax never assumes where the data live).
      ethucy_gamma, ethucy_window: ACI's step size and window there.
    """

    recordings: int = 4500
    split: tuple[int, int, int] = (2000, 2000, 500)
    predictor: PredictorName = "cv"
    epochs: int = 30
    delta: float = 0.05
    T: int = 20
    joint_fit: int = 1000
    reps: int = 10
    partition_seed: int = 1000
    seed: int = 0
    shift_speed: float = 1.5
    shift_episodes: int = 600
    shift_seed: int = 7
    aci_gamma: float = 0.002
    aci_window: int = 300
    ethucy: str = ""
    ethucy_gamma: float = 0.005
    ethucy_window: int = 500

    def __post_init__(self):
        n = "RegionsConfig."
        check_int(n + "recordings", self.recordings, 1)
        if len(self.split) != 3:
            raise ValueError(f"{n}split must be (train, cal, test) counts; got {self.split!r}.")
        for name, c in zip(("train", "cal", "test"), self.split, strict=True):
            check_int(f"{n}split[{name}]", c, 1)
        if sum(self.split) > self.recordings:
            raise ValueError(
                f"{n}split {tuple(self.split)} needs {sum(self.split)} recordings; "
                f"recordings={self.recordings}."
            )
        check_choice(n + "predictor", self.predictor, ("social_lstm", "lstm", "cv"))
        check_int(n + "epochs", self.epochs, 1)
        check_probability(n + "delta", self.delta)
        check_int(n + "T", self.T, 1)
        check_int(
            n + "joint_fit (fit recordings; the rest of split[cal] calibrate)",
            self.joint_fit,
            1,
            self.split[1] - 1,
        )
        check_int(n + "reps", self.reps, 1)
        check_seed(n + "partition_seed", self.partition_seed)
        check_seed(n + "seed", self.seed)
        check_real(n + "shift_speed", self.shift_speed, 0.0, lo_open=True)
        check_int(n + "shift_episodes", self.shift_episodes, 1)
        check_seed(n + "shift_seed", self.shift_seed)
        if self.shift_seed == self.seed:
            raise ValueError(
                f"{n}shift_seed must differ from the calibration seed {self.seed} (the "
                f"shifted scenes are fresh draws); got {self.shift_seed}."
            )
        check_real(n + "aci_gamma", self.aci_gamma, 0.0, lo_open=True)
        check_int(n + "aci_window", self.aci_window, 1)
        check_real(n + "ethucy_gamma", self.ethucy_gamma, 0.0, lo_open=True)
        check_int(n + "ethucy_window", self.ethucy_window, 1)

    @classmethod
    def quick(cls) -> RegionsConfig:
        """Scenario 1's quick data (1200 recordings split 400/600/200; K = 600 still
        gives finite Bonferroni regions at δ/T = 0.0025), 3 partitions of 300 + 300,
        200 shifted episodes."""
        return cls(
            recordings=1200, split=(400, 600, 200), joint_fit=300, reps=3, shift_episodes=200
        )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class CoverageConfig:
    """The coverage study (:mod:`cpjax.studies.coverage`): Theorem 1's regions with the
    constant-velocity predictor, their coverage on held-out recordings over repeated
    calibration/test splits of the same recordings (defaults: the committed
    ``results/coverage``).

    Attributes:
      recordings: ORCA recordings (scenario 1's simulator at mission length T).
      cal, test: calibration and test recordings of each split.
      reps: splits, the split ``rep`` drawn with seed ``seed + rep`` (they overlap, so
        the standard error over them is optimistic).
      delta, T: failure probability and mission length, with H = T.
      seed: the recordings' seed and the first split's.
    """

    recordings: int = 2500
    cal: int = 2000
    test: int = 500
    reps: int = 20
    delta: float = 0.05
    T: int = 20
    seed: int = 0

    def __post_init__(self):
        n = "CoverageConfig."
        check_int(n + "recordings", self.recordings, 1)
        check_int(n + "cal", self.cal, 1)
        check_int(n + "test", self.test, 1)
        if self.cal + self.test > self.recordings:
            raise ValueError(
                f"{n}cal + test = {self.cal + self.test} needs that many recordings; "
                f"recordings={self.recordings}."
            )
        check_int(n + "reps (at least 2 for a standard error)", self.reps, 2)
        check_probability(n + "delta", self.delta)
        check_int(n + "T", self.T, 1)
        check_seed(n + "seed", self.seed)

    @classmethod
    def quick(cls) -> CoverageConfig:
        """1200 recordings split 600/600 five times (K = 600 gives finite regions at
        δ/T = 0.0025)."""
        return cls(recordings=1200, cal=600, test=600, reps=5)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


#: the leave-one-out benchmarks of ETH/UCY (the names of :data:`cpjax.data.ethucy.BENCHMARKS`)
ETHUCY_BENCHMARKS = ("eth", "hotel", "univ", "zara1", "zara2")


@dataclasses.dataclass(frozen=True)
class EthucyConfig:
    """The ETH/UCY study (:mod:`cpjax.studies.ethucy`): per leave-one-out benchmark, the
    accuracy of constant velocity, the LSTM and the social LSTM, and the joint coverage
    of Theorem 1's regions C_{τ|0} on real pedestrians (defaults: the committed
    ``results/ethucy``).

    Attributes:
      data: the ETH/UCY folder (with splits.json; ``cpjax data ethucy`` writes one). It
        is required ("": none given; cpjax never assumes where the data live).
      benchmarks: the benchmarks run, each once, in this order.
      predictors: the predictors compared on each, in this order: "cv" (constant
        velocity), "lstm" and "social_lstm" (trained on the benchmark's train scenes).
      obs, pred: observed and predicted samples of a window (Δ = 0.4 s); T = H = pred.
      agents: pedestrians per window (the focal one and its nearest neighbours).
      train_stride, test_stride: the windows' stride in the train and val scenes and in
        the held-out scene.
      max_train, max_val: train and val windows kept per benchmark (a seeded subset when
        there are more).
      epochs, patience: the LSTMs' training epochs and early-stopping patience (on the
        val scenes' windows).
      reps: seeded random halves of the held-out scene (the exchangeable setting), the
        half ``rep`` drawn with seed ``seed + rep``.
      delta: failure probability over the τ = 1..pred regions at t = 0 (δ̄ = δ/pred).
      seed: the subsets', the training's and the first half's seed.
    """

    data: str = ""
    benchmarks: tuple[str, ...] = ETHUCY_BENCHMARKS
    predictors: tuple[PredictorName, ...] = ("cv", "lstm", "social_lstm")
    obs: int = 8
    pred: int = 12
    agents: int = 3
    train_stride: int = 2
    test_stride: int = 1
    max_train: int = 3000
    max_val: int = 600
    epochs: int = 4
    patience: int = 3
    reps: int = 20
    delta: float = 0.05
    seed: int = 0

    def __post_init__(self):
        n = "EthucyConfig."
        if not isinstance(self.data, str):
            raise ValueError(f"{n}data must be a folder name (a string); got {self.data!r}.")
        if not self.benchmarks:
            raise ValueError(f"{n}benchmarks is empty; name some of {ETHUCY_BENCHMARKS}.")
        for b in self.benchmarks:
            check_choice(n + "benchmarks[...]", b, ETHUCY_BENCHMARKS)
        if len(set(self.benchmarks)) != len(self.benchmarks):
            raise ValueError(f"{n}benchmarks names one twice; got {tuple(self.benchmarks)}.")
        if not self.predictors:
            raise ValueError(f"{n}predictors is empty; name some of ('cv', 'lstm', 'social_lstm').")
        for p in self.predictors:
            check_choice(n + "predictors[...]", p, ("cv", "lstm", "social_lstm"))
        if len(set(self.predictors)) != len(self.predictors):
            raise ValueError(f"{n}predictors names one twice; got {tuple(self.predictors)}.")
        check_int(n + "obs (at least 2 samples for a velocity)", self.obs, 2)
        check_int(n + "pred", self.pred, 1)
        check_int(n + "agents", self.agents, 1)
        check_int(n + "train_stride", self.train_stride, 1)
        check_int(n + "test_stride", self.test_stride, 1)
        check_int(n + "max_train", self.max_train, 2)
        check_int(n + "max_val", self.max_val, 1)
        check_int(n + "epochs", self.epochs, 1)
        check_int(n + "patience", self.patience, 1)
        check_int(n + "reps (at least 2 for a standard error)", self.reps, 2)
        check_probability(n + "delta", self.delta)
        check_seed(n + "seed", self.seed)

    @classmethod
    def quick(cls, data: str = "") -> EthucyConfig:
        """One benchmark (zara1: its 2356 held-out windows give halves of 1178 ≥ 239,
        finite regions), the LSTMs trained 1 epoch on 500 windows, 5 halves."""
        return cls(data=data, benchmarks=("zara1",), max_train=500, max_val=200, epochs=1, reps=5)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
