"""The coverage study: conformal coverage of Theorem 1's regions over repeated splits
(:class:`~cpjax.studies.config.CoverageConfig`).

Scenario-1 recordings (ORCA circle crossing, 3 pedestrians, Δ = 1/8 s), the C table
calibrated with the constant-velocity predictor at δ over T = H steps, and the two
events of Theorem 1 checked on held-out test recordings: eq. thm1_1 (all τ-step regions
at t = 0) and eq. thm1_2 (all one-step regions), with each region's marginal coverage
(Lemma 1). Repeated over ``reps`` seeded calibration/test splits of the same recordings
(the splits overlap, so the standard error is optimistic); a claim "holds" when its mean
over the splits plus two standard errors reaches its guarantee.

No robot is planned: ``metrics.json`` has no episode cells; its numbers are its fields
(``claims``, ``splits``), the region map of every split's C_{τ|0} and ``table.md``.
``coverage.json`` keeps the layout ``experiments/quick_coverage.py`` wrote.

    cpjax reproduce coverage [--quick]
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cpjax.conformal import calibrate, evaluate_coverage, min_calibration_size
from cpjax.predictors.base import Predictor
from cpjax.predictors.config import TrainConfig
from cpjax.studies.base import Calibration, Context, Data, Prepared, Report, TrainedStudy
from cpjax.studies.cache import PredictorSpec
from cpjax.studies.config import CoverageConfig

__all__ = ["CLAIMS", "CoverageConfig", "CoverageResults", "CoverageStudy"]

TITLE = "Quick reproduction: coverage of the Theorem-1 regions"
#: the claims checked: key of the coverage report → how the table names it
CLAIMS = {
    "joint_t0": "all τ-step regions at t = 0 (eq. thm1_1)",
    "one_step": "all one-step regions (eq. thm1_2)",
    "marginal": "each (t, κ) region, marginal (Lemma 1)",
}


@dataclasses.dataclass(frozen=True)
class CoverageResults:
    """Every split's seed, C_{τ|0} and coverage report (``splits``), the claims' mean,
    standard error, guarantee and verdict over them (``claims``), and the generator's
    report of the recordings (``generation``)."""

    splits: list[dict[str, Any]]
    claims: dict[str, dict[str, Any]]
    generation: dict[str, Any]


@dataclasses.dataclass(frozen=True)
class CoverageStudy(TrainedStudy[CoverageConfig, Calibration | None, CoverageResults]):
    """The coverage study: one set of ORCA recordings, ``reps`` calibration/test splits
    of it, Theorem 1's table and its coverage per split."""

    config: CoverageConfig = CoverageConfig()
    name = "coverage"

    @property
    def seed(self) -> int:
        return self.config.seed

    def data(self, ctx: Context) -> Data:
        """The ORCA recordings (the cache's). Every split draws its calibration and test
        recordings from all of them (``episodes``), so ``cal`` and ``test`` are all of
        them, and nothing trains on ``train``."""
        from cpjax.sim.circle_crossing import CircleCrossingConfig

        cfg = self.config
        traj, _ = ctx.cache.orca(
            cfg.recordings, cfg.seed, CircleCrossingConfig(T=cfg.T), ctx.progress
        )
        return Data(train=traj, cal=traj, test=traj)

    def predictor_spec(self) -> PredictorSpec:
        """Constant velocity (nothing to train)."""
        return PredictorSpec("cv", TrainConfig(), "coverage_cv")

    def calibrate(self, predictor: Predictor, data: Data) -> Calibration | None:
        """None: every split calibrates its own table (``episodes``)."""
        return None

    def episodes(self, prep: Prepared, ctx: Context) -> CoverageResults:
        cfg, traj, cv = self.config, prep.data.cal, prep.predictor
        rows = []
        with ctx.lap("splits"):
            for rep in range(cfg.reps):
                cal, test = traj.split([cfg.cal, cfg.test], seed=cfg.seed + rep)
                table = calibrate(cv, cal, cfg.delta, cfg.T)
                cov = evaluate_coverage(cv, table, test)
                rows.append(
                    {
                        "split_seed": cfg.seed + rep,
                        "C_t0": table.C[0].tolist(),
                        "coverage": cov.to_dict(),
                    }
                )
                ctx.log("split %2d: joint t=0 %s; one-step %s", rep, cov.joint_t0, cov.one_step)
        j0 = np.array([r["coverage"]["joint_t0"]["rate"] for r in rows])
        j1 = np.array([r["coverage"]["one_step"]["rate"] for r in rows])
        mg = np.array([r["coverage"]["marginal_pooled"]["mean"] for r in rows])
        g, gbar = 1 - cfg.delta, 1 - cfg.delta / cfg.T

        def claim(x: np.ndarray, guaranteed: float) -> dict[str, Any]:
            mean, sem = float(x.mean()), float(x.std(ddof=1) / np.sqrt(len(x)))
            return {
                "mean": mean,
                "sem": sem,
                "guaranteed": guaranteed,
                "holds": bool(x.mean() + 2 * sem >= guaranteed),
            }

        claims = {"joint_t0": claim(j0, g), "one_step": claim(j1, g), "marginal": claim(mg, gbar)}
        return CoverageResults(rows, claims, dict(traj.meta.get("report", {})))

    def figures(self, prep: Prepared, res: CoverageResults, ctx: Context) -> None:
        """None: the report draws the splits' C_{τ|0} from the metrics."""

    def report(self, prep: Prepared, res: CoverageResults, wall_s: float) -> Report:
        from cpjax.io import dumps_strict
        from cpjax.provenance import provenance
        from cpjax.results.schema import document, region_map

        cfg, data = self.config, prep.data.cal
        predictor = prep.predictor.config()
        k_min = min_calibration_size(cfg.delta, cfg.T)
        legacy = {  # the layout experiments/quick_coverage.py wrote
            "experiment": "quick_coverage",
            "data": dict(data.meta.items()),
            "predictor": predictor,
            "min_calibration_size": k_min,
            "summary": res.claims,
            "splits": res.splits,
            "provenance": provenance(cfg.to_dict(), cfg.seed, wall_s),
        }
        doc = document(
            "coverage",
            [],  # no episodes: the study's numbers are its fields below
            title=TITLE,
            regions=[
                region_map(
                    f"C_{{τ|0}} of each split (δ = {cfg.delta:g}, T = {cfg.T}, K = {cfg.cal})",
                    [r["C_t0"] for r in res.splits],
                    "split seed",
                    "κ (steps ahead)",
                    [str(r["split_seed"]) for r in res.splits],
                )
            ],
            summary=[f"predictor: {predictor['name']}"]
            + [
                f"{CLAIMS[k]}: {v['mean']:.4f} ± {v['sem']:.4f} "
                f"(guaranteed ≥ {v['guaranteed']:.4f})"
                for k, v in res.claims.items()
            ],
            predictor=prep.predictor_info,
            data=dict(data.meta.items()),
            min_calibration_size=k_min,
            claims=res.claims,
            splits=res.splits,
        )
        texts = {
            "table.md": markdown(cfg, data.meta, res, wall_s),
            "coverage.json": dumps_strict(legacy, indent=2) + "\n",
        }
        return Report(doc, texts)


def markdown(cfg: CoverageConfig, meta: dict[str, Any], res: CoverageResults, wall_s: float) -> str:
    """The study's table.md."""
    gen = res.generation
    lines = [
        f"# {TITLE}",
        "",
        f"Data: {cfg.recordings} scenario-1 recordings (`{meta['generator']}`, seed "
        f"{cfg.seed}; generation rejected {gen.get('rejected', '?')} of "
        f"{gen.get('simulated', '?')}), {cfg.reps} random splits into {cfg.cal} calibration / "
        f"{cfg.test} test. Predictor: constant velocity. δ = {cfg.delta}, T = H = {cfg.T}, "
        f"δ̄ = δ/T = {cfg.delta / cfg.T:g}.",
        "",
        "| claim | mean over splits | ± s.e. | guaranteed | holds |",
        "|---|---|---|---|---|",
    ]
    for k, v in res.claims.items():
        lines.append(
            f"| {CLAIMS[k]} | {v['mean']:.4f} | {v['sem']:.4f} | ≥ {v['guaranteed']:.4f} | "
            f"{'yes' if v['holds'] else 'NO'} |"
        )
    lines += ["", f"Wall time: {wall_s:.1f} s. Written by `cpjax reproduce coverage`.", ""]
    return "\n".join(lines)
