"""``cpjax evaluate``: calibrate on the user's recordings, then run the controllers on the
user's test recordings, as a study on the skeleton (:class:`~cpjax.studies.base.Study`).

    cpjax evaluate --cal cal.npz --test test.npz --T 20 --x0=-5,0,0,0 --goal 5,0 --out m.json

The config is :class:`~cpjax.studies.config.EvaluateConfig` (the command line's flags).
Its hooks: ``data`` reads the two recordings files, ``predictor`` loads "cv" or a
checkpoint directory (:func:`~cpjax.predictors.load_predictor`), ``calibrate`` makes
Theorem 1's table at (δ, T, H) (:func:`~cpjax.conformal.calibrate`), ``episodes`` runs
each controller of ``modes`` with the config's planner at the test recordings' Δ, and
``report`` is the metrics document (schema ``cpjax.metrics/1``: one cell per
controller, the table). It writes one file, the ``--out`` path (``output = "file"``: no
cache, records, texts or figures); :func:`summary_lines` are the lines the command
prints.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

from cpjax.data.trajectories import Trajectories
from cpjax.predictors.base import Predictor
from cpjax.studies.base import Calibration, Context, Prepared, Report, Study
from cpjax.studies.config import EvaluateConfig

if TYPE_CHECKING:  # the episodes are imported inside the hooks (a cheap import)
    from cpjax.episodes.metrics import Metrics

__all__ = ["EvaluateRuns", "EvaluateStudy", "Recordings", "summary_lines"]


@dataclasses.dataclass(frozen=True)
class Recordings:
    """The user's recordings: ``cal`` calibrates the table, ``test`` holds one episode
    per recording."""

    cal: Trajectories
    test: Trajectories


@dataclasses.dataclass(frozen=True)
class EvaluateRuns:
    """Per controller ("open", "closed"), in the config's order, its metrics."""

    metrics: dict[str, Metrics]


#: what the first stages give the episodes and the report
EvaluatePrepared = Prepared[Recordings, Predictor, Calibration]


@dataclasses.dataclass(frozen=True)
class EvaluateStudy(Study[EvaluateConfig, Recordings, Predictor, Calibration, EvaluateRuns]):
    """The user's recordings, their predictor, Theorem 1's table and the controllers
    (module docstring)."""

    config: EvaluateConfig = EvaluateConfig()
    name = "evaluate"
    output = "file"

    @property
    def seed(self) -> None:
        """None: nothing is drawn at random (the recordings and the predictor are given)."""
        return None

    def _needed(self, field: str) -> Any:
        value = getattr(self.config, field)
        if value is None:
            raise ValueError(
                f"EvaluateConfig.{field} is None: the evaluate study needs it (the command "
                f"line's --{field})."
            )
        return value

    def data(self, ctx: Context) -> Recordings:
        """The calibration and test recordings files."""
        cal, test = self._needed("cal"), self._needed("test")
        return Recordings(Trajectories.load(cal), Trajectories.load(test))

    def predictor(self, data: Recordings, ctx: Context) -> tuple[Predictor, dict[str, Any]]:
        """ "cv" or the checkpoint directory (a social LSTM checked against the data)."""
        from cpjax.predictors import load_predictor

        return load_predictor(self.config.predictor, data.cal.num_agents), {
            "name": self.config.predictor
        }

    def calibrate(self, predictor: Predictor, data: Recordings) -> Calibration:
        """Theorem 1's table at (δ, T, H) from the calibration recordings."""
        from cpjax.conformal import calibrate

        cfg = self.config
        return Calibration(calibrate(predictor, data.cal, cfg.delta, self._needed("T"), cfg.H))

    def episodes(self, prep: EvaluatePrepared, ctx: Context) -> EvaluateRuns:
        """Each controller of ``modes`` on every test recording, at the recordings' Δ."""
        import numpy as np

        from cpjax.episodes import run_episodes
        from cpjax.episodes.metrics import summarize

        cfg, table, test = self.config, prep.calibration.table, prep.data.test
        mpc = dataclasses.replace(cfg.mpc, dt=test.dt)
        x0, goal = np.array(self._needed("x0")), np.array(self._needed("goal"))
        metrics = {}
        for mode in cfg.modes:
            with ctx.lap(f"{mode}_loop"):
                r = run_episodes(
                    mpc,
                    prep.predictor,
                    table,
                    test,
                    x0,
                    goal,
                    mode=mode,
                    solver=cfg.solver,
                    processes=cfg.processes,
                    progress=ctx.progress,
                )
            metrics[mode] = summarize(r, table)
        return EvaluateRuns(metrics)

    def figures(self, prep: EvaluatePrepared, runs: EvaluateRuns, ctx: Context) -> None:
        pass  # one metrics file: nothing is drawn

    def report(self, prep: EvaluatePrepared, runs: EvaluateRuns, wall_s: float) -> Report:
        """One cell per controller (keys: its mode, the SQP planner, the table's
        policy) and the table; no texts (the command prints :func:`summary_lines`)."""
        from cpjax.results import schema

        table = prep.calibration.table
        cells = [
            schema.Cell(
                {"mode": mode, "planner": "sqp", "policy": table.method},
                schema.controller_label(mode),
                m,
            )
            for mode, m in runs.metrics.items()
        ]
        doc = schema.document("evaluate", cells, title="cpjax evaluate", table=table.to_dict())
        return Report(doc, {})


def summary_lines(doc: dict[str, Any]) -> list[str]:
    """What ``cpjax evaluate`` prints of its document: each controller's verdict line,
    the metrics table and the verdicts' legend."""
    from cpjax.episodes.metrics import table_rows
    from cpjax.episodes.safety import verdict_legend
    from cpjax.results.schema import read

    metrics = {c.keys["mode"]: c.metrics for c in read(doc, "cpjax evaluate's metrics").cells}
    lines = [f"{mode} loop: {m.verdict_line}" for mode, m in metrics.items()]
    return [*lines, "\n".join(table_rows(metrics)), "verdicts: " + verdict_legend()]
