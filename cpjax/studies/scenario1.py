"""The paper's scenario 1, end to end: ORCA data, a trained predictor, conformal regions
at δ = 0.05 over T = 20, and open- and closed-loop MPC on every test episode.

The robot (the kinematic bicycle, Δ = 1/8 s) starts at rest at (−5, 0) heading +x and
must end within 0.25 m of (5, 0) after T = 20 steps, crossing the circle-crossing scene
(radius 4 m, 3 pedestrians) while keeping ‖p_τ − Ŷ_{τ|t,j}‖ ≥ ε + C_{τ|t}. The paper
does not print the robot's start and goal; these give a J of the paper's size.

The safety distance is ε = 0.5 m (:data:`cpjax.bodies.SAFETY_DISTANCE`: ORCA's
pedestrian radius 0.3 m plus the robot's 0.2 m, the paper's own example c = ‖x − y‖ − 0.5),
used by the planner and by the violation metric alike. The paper's figure uses ε = 0,
where c is a distance and can never be negative; that run is repeated (``paper_eps0``)
only to compare J with the paper, and its violation column reads "not measurable at
ε = 0". Data and checkpoints are cached under ``cache_dir`` and rebuilt when missing;
results go to ``out``.

:class:`Scenario1Study` also gives the δ × H sweep and the shift study their data,
predictor and calibration (their ``scenario`` is a :class:`Scenario1Config`).
"""

from __future__ import annotations

import abc
import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np

from cpjax.conformal import calibration_scores, min_calibration_size, table_from_scores
from cpjax.conformal.quantile import bonferroni_delta, conformal_quantile
from cpjax.conformal.table import RegionTable
from cpjax.data.trajectories import Trajectories
from cpjax.planning.config import MPCConfig
from cpjax.predictors.base import Predictor
from cpjax.predictors.config import TrainConfig
from cpjax.studies.base import (
    CalT,
    ConfigT,
    Context,
    Data,
    Prepared,
    Report,
    ResultsT,
    ScoredCalibration,
    TrainedStudy,
)
from cpjax.studies.cache import PredictorSpec, cache_key
from cpjax.studies.config import Scenario1Config
from cpjax.types import MODES, Mode

if TYPE_CHECKING:  # the episodes are imported inside the hooks (a cheap import)
    from cpjax.episodes.metrics import Metrics

PAPER = {
    "coverage_t0": "498/500",
    "cost_open_loop": 414.0,
    "cost_closed_loop": 367.1,
    "delta": 0.05,
    "data": "4500 ORCA recordings (TrajNet++), 2000/2000/500",
    "solver": "CasADi + Ipopt",
}


def scene_run_fields(
    cfg: Scenario1Config,
    prep: Prepared[Data, Predictor, Any],
    test: Trajectories,
    mpc: MPCConfig | None = None,
) -> dict[str, str]:
    """The digests of what determines a cell on ``test`` besides the study's config
    (:func:`cpjax.studies.cells.run_fields`: the planner, the predictor's parameters,
    the calibration and test recordings, start, goal, T, solver, version), for cell ids
    that a retrained predictor or regenerated data cannot match."""
    from cpjax.studies.cells import run_fields

    return run_fields(
        cfg.mpc if mpc is None else mpc,
        prep.predictor,
        prep.data.cal,
        test,
        np.array(cfg.x0),
        np.array(cfg.goal),
        cfg.T,
        cfg.solver,
        {"predictor": prep.predictor_info["name"]},
    )


def run_controller(
    cfg: Scenario1Config,
    mode: str,
    mpc: MPCConfig,
    predictor: Predictor,
    table: RegionTable,
    test: Trajectories,
    preds: Any,
    **kw: Any,
) -> Any:  # a BatchResult
    """One controller ("open" or "closed") on scenario 1's test episodes: ``cfg``'s
    planner (:class:`~cpjax.studies.config.PlannerConfig`) built for ``mpc``, the robot's
    start and goal, solver, threads and processes of ``cfg``."""
    from cpjax.episodes import run_episodes

    return run_episodes(
        cfg.planner.build(mpc),
        predictor,
        table,
        test,
        np.array(cfg.x0),
        np.array(cfg.goal),
        mode=mode,
        workers=cfg.workers,
        processes=cfg.processes,
        predictions=preds,
        solver=cfg.solver,
        **kw,
    )


@dataclasses.dataclass(frozen=True)
class Scenario1Runs:
    """The episodes of scenario 1: the test predictions, and per run ("open", "closed",
    and at the paper's ε = 0 "open_eps0", "closed_eps0") its BatchResult and metrics."""

    preds: Any  # cpjax.episodes.Predictions
    results: dict[str, Any]  # key → cpjax.episodes.BatchResult
    metrics: dict[str, Metrics]


#: what the first stages give a study on scenario 1's data, predictor and Theorem 1's table
Scenario1Prepared = Prepared[Data, Predictor, ScoredCalibration]


class Scenario1Base(TrainedStudy[ConfigT, CalT, ResultsT]):
    """A study on scenario 1's data and predictor (its :attr:`scenario`, a
    :class:`Scenario1Config`): the ORCA recordings split, the predictor trained on them.
    The paper's scenario 1, the δ × H sweep, the shift, adaptive and planners studies
    are its subclasses."""

    @property
    @abc.abstractmethod
    def scenario(self) -> Scenario1Config:
        """The scenario-1 settings of the data, predictor and calibration (the sweep and
        the other studies hold theirs inside their own config)."""

    @property
    def seed(self) -> int:
        return self.scenario.seed

    def data(self, ctx: Context) -> Data:
        """The ORCA recordings (cached) and their train/cal/test split."""
        from cpjax.sim.circle_crossing import CircleCrossingConfig, generate_circle_crossing

        cfg = self.scenario
        sim = CircleCrossingConfig(T=cfg.T)

        def simulate():
            return generate_circle_crossing(cfg.recordings, cfg.seed, sim, progress=ctx.progress)[0]

        name = f"orca_{cfg.recordings}_{cfg.seed}_{cache_key(sim.to_dict())}"
        traj = ctx.cache.trajectories(name, simulate)
        return Data(*traj.split(list(cfg.split), seed=cfg.seed))

    def predictor_spec(self) -> PredictorSpec:
        """Constant velocity, or an LSTM trained on the train split (the checkpoint is
        keyed by the data, model, epochs and seed)."""
        cfg = self.scenario
        return PredictorSpec(
            model=cfg.predictor,
            train=TrainConfig(epochs=cfg.epochs, seed=cfg.seed),
            tag=f"scenario1_{cfg.predictor}",
            identity=(cfg.recordings, cfg.split, cfg.seed, cfg.predictor),
        )


class Scenario1TableBase(Scenario1Base[ConfigT, ScoredCalibration, ResultsT]):
    """A study on scenario 1's data, predictor and Theorem 1's table at (δ, T = H) with
    its calibration scores (all of :class:`Scenario1Base`'s but the sweep, which
    calibrates per cell)."""

    def calibrate(self, predictor: Predictor, data: Data) -> ScoredCalibration:
        """Theorem 1's table from one sweep of the calibration set, with the scores
        Fig. 2 draws."""
        cfg = self.scenario
        scores, defined = calibration_scores(predictor, data.cal, cfg.T, cfg.T)
        R = np.asarray(scores)
        table = table_from_scores(R, cfg.delta, cfg.T, defined=defined)
        return ScoredCalibration(table, R, defined)


@dataclasses.dataclass(frozen=True)
class Scenario1Study(Scenario1TableBase[Scenario1Config, Scenario1Runs]):
    """Scenario 1: ORCA recordings, the trained predictor, Theorem 1's table at
    (δ, T = H), both controllers at ε and (``paper_eps0``) at the paper's ε = 0."""

    config: Scenario1Config = Scenario1Config()
    name = "scenario1"

    @property
    def scenario(self) -> Scenario1Config:
        return self.config

    def episodes(self, prep: Scenario1Prepared, ctx: Context) -> Scenario1Runs:
        from cpjax.episodes import Predictions
        from cpjax.episodes.metrics import summarize
        from cpjax.episodes.slack_check import slack_split

        cfg, table, test = self.config, prep.calibration.table, prep.data.test
        with ctx.lap("predictions"):
            preds = Predictions.of(prep.predictor, test, cfg.T, cfg.T)
        runs: list[tuple[str, Mode, MPCConfig]] = [(mode, mode, cfg.mpc) for mode in Mode]
        if cfg.mpc.safety != "samples":  # the ablation: the paper's sample-time planner
            samples = dataclasses.replace(cfg.mpc, safety="samples")
            runs += [(f"{m}_samples", m, samples) for m in Mode]
        if cfg.paper_eps0:  # the paper's ε = 0, for its cost comparison only
            eps0 = dataclasses.replace(cfg.mpc, eps=0.0)
            runs += [(f"{m}_eps0", m, eps0) for m in Mode]
        results: dict[str, Any] = {}
        metrics: dict[str, Metrics] = {}
        for key, mode, mpc in runs:
            with ctx.lap(f"{key}_loop"):
                r = run_controller(
                    cfg,
                    mode,
                    mpc,
                    prep.predictor,
                    table,
                    test,
                    preds,
                    progress=ctx.progress,
                    executor=ctx.executor,
                )
            results[key], metrics[key] = r, summarize(r, table)
            if mpc.eps > 0:  # did the slack episodes have a slack-free plan? (Ipopt)
                with ctx.lap(f"{key}_slack_check"):
                    metrics[key] = dataclasses.replace(
                        metrics[key], slack_check=slack_split(mpc, r, test, preds, cfg.goal)
                    )
            ctx.log("%s loop: %s", key, metrics[key].verdict_line)
        return Scenario1Runs(preds, results, metrics)

    def figures(self, prep: Scenario1Prepared, runs: Scenario1Runs, ctx: Context) -> None:
        """Fig. 2 (score histograms with C lines), Fig. 3 (snapshots) and the GIF."""
        from cpjax.plots import figures as figs

        cfg, cal = self.config, prep.calibration
        test, table, out = prep.data.test, cal.table, ctx.out
        # Fig. 2's lines: the quantile at δ/T' of the same scores for several T' (only
        # those the calibration set can make finite: K ≥ min_calibration_size(δ, T')):
        # per-cell levels drawn for comparison, not tables of a T'-step mission
        K = cal.scores.shape[0]
        C_by_T = {
            T_: np.where(
                cal.defined,
                np.asarray(conformal_quantile(cal.scores, bonferroni_delta(cfg.delta, T_))),
                np.nan,
            ).tolist()
            for T_ in (1, 5, 10, 20)
            if K >= min_calibration_size(cfg.delta, T_)
        }
        # the paper's Fig. 2 cells (t = 10, τ = 15, 18); short missions: their middle
        ft, taus = (10, (15, 18)) if cfg.T >= 18 else (cfg.T // 2, (cfg.T // 2 + 1, cfg.T))
        figs.score_histograms(cal.scores, C_by_T, out / "fig2_scores.png", ft, taus, cfg.mpc.dt)
        e = cfg.figure_episode
        g = (cfg.T, cfg.goal, cfg.mpc.r_goal)
        shown = {m: runs.results[m] for m in MODES}
        figs.snapshots(*g, test, runs.preds, table, shown, e, out / "fig3_snapshots.png")
        figs.animation(*g, test, runs.preds, table, runs.results["closed"], e, out / "episode.gif")
        # per-episode records for the report: its worst episodes by margin, drawn
        from cpjax.report.record import record_cell

        scene = figs.Scene(test, runs.preds, table, cfg.goal, cfg.mpc.r_goal)
        for key, r in runs.results.items():
            drawn = scene if key in MODES else None
            record_cell(out, {"controller": key}, r, table, drawn)

    def report(self, prep: Scenario1Prepared, runs: Scenario1Runs, wall_s: float) -> Report:
        from cpjax.episodes.metrics import table_rows
        from cpjax.report.record import cell_slug
        from cpjax.results import schema

        cfg, m, pinfo = self.config, runs.metrics, prep.predictor_info
        t = prep.calibration.table
        cells = [
            schema.Cell(
                {"controller": k, "planner": cfg.planner.name, "policy": t.method},
                schema.controller_label(k),
                mk,
                cell_slug({"controller": k}),  # the record figures() wrote
            )
            for k, mk in m.items()
        ]
        doc = schema.document(
            "scenario1",
            cells,
            regions=[
                schema.table_region_map(
                    t.to_dict(),
                    schema.table_caption(t),
                )
            ],
            summary=[f"predictor: {pinfo['name']}"],
            paper=PAPER,
            predictor=pinfo,
            table=t.to_dict(),
        )
        return Report(doc, {"table.md": _table_md(cfg, m, pinfo, table_rows(m), wall_s)})


def _safety_words(safety: str) -> str:
    return (
        "over each whole interval between samples (continuous-time safety, "
        '`MPCConfig.safety = "continuous"`)'
        if safety == "continuous"
        else "at the sample times only (the paper's planner)"
    )


def _table_md(cfg, m, pinfo, rows, wall) -> str:
    from cpjax.episodes.metrics import fmt_rate, guarantee_text, legend_md, verdict_md

    o, c = m["open"], m["closed"]
    cov = c.coverage.joint_t0
    one = c.coverage.one_step
    eps = cfg.mpc.eps
    paper_cost = {k: m.get(f"{k}_eps0", m[k]).cost.all.mean for k in MODES}
    cost_note = "ε = 0, as the paper" if cfg.paper_eps0 else f"ε = {eps:g}"
    lines = [
        "# Scenario 1: ours beside the paper",
        "",
        f"Predictor: {pinfo['name']}; δ = {cfg.delta}, T = {cfg.T}, "
        f"{cfg.split[0]}/{cfg.split[1]}/{cfg.split[2]} recordings (train/cal/test), "
        f"QP solver {cfg.solver}; safety distance ε = {eps:g} m (pedestrian 0.3 m + robot "
        f"0.2 m); wall time {wall:.0f} s."
        + ("" if cfg.planner.name == "sqp" else f" Planner: `{cfg.planner.name}`."),
        "",
        "| quantity | paper | cpjax |",
        "|---|---|---|",
        f"| test recordings inside all C_τ\\|0 | {PAPER['coverage_t0']} | "
        f"{cov.covered}/{cov.total} ({guarantee_text(cov.guaranteed)}) |",
        f"| test recordings inside all one-step C_t+1\\|t (Theorem 3's event) | — | "
        f"{one.covered}/{one.total} [{one.ci95[0]:.3f}, {one.ci95[1]:.3f}] "
        f"({guarantee_text(one.guaranteed)}) |",
        f"| mean cost J, open loop ({cost_note}) | {PAPER['cost_open_loop']} | "
        f"{paper_cost['open']:.1f} |",
        f"| mean cost J, closed loop ({cost_note}) | {PAPER['cost_closed_loop']} | "
        f"{paper_cost['closed']:.1f} |",
        f"| runs with a violation at ε = {eps:g}, open loop (95 % CI) | — | "
        f"{fmt_rate(o.violations)} (bound δ = {cfg.delta}) |",
        f"| runs with a violation at ε = {eps:g}, closed loop (95 % CI) | — | "
        f"{fmt_rate(c.violations)} (bound δ = {cfg.delta}) |",
        f"| verdict, open / closed loop | — | {o.verdict.text} / {c.verdict.text} |",
        "",
        f"The planner keeps its regions {_safety_words(cfg.mpc.safety)}; the rows "
        "`open_samples` and `closed_samples` are the ablation with the paper's sample-time "
        "planner on the same episodes. Violations count the continuous margin (the robot "
        "and the pedestrians moving linearly between samples); “at samples” counts τ = 1..T "
        "only. A slack episode applied a plan that used region slack; the reference Ipopt, "
        "with hard regions, re-solved each such step from several starts to tell whether a "
        "slack-free plan existed (the planner's weakness) or not. Costs are the "
        "paper's J = Σ v² averaged over all episodes (the headline); the mean over the "
        "episodes that reached the goal is beside it. At ε = 0 the margin is a distance, "
        "so violations are not measurable there.",
        "",
        *rows,
        "",
        legend_md(),
        "",
        *verdict_md("Open loop", o),
        "",
        *verdict_md("Closed loop", c),
        "",
        "Why the numbers differ from the paper's: the recordings are ours (cpjax's ORCA "
        "port of TrajNet++'s circle crossing; the authors' scenes are not public), the "
        "robot's start and goal are not given in the paper (ours: (−5, 0) at rest to "
        "(5, 0), 10 m in 2.5 s), the solver is SQP on sparse QPs instead of Ipopt, and the "
        "planner carries an L1 slack (penalty 1e4) on the regions for recursive "
        "feasibility; the episodes that applied a plan with slack are counted above and "
        "make the verdict CERTIFIED at best (the measurement's claim, not the theorems'), "
        "since the theorems assume none.",
        "",
    ]
    return "\n".join(lines)
