"""The Study skeleton: config → data → predictor → calibrate → episodes → report.

A study is a frozen config plus hooks. :meth:`Study.run` is the one skeleton every study
goes through: it locks the results folder, opens the cache, times each stage, calls the
hooks in order and writes what every study writes (the metrics file with the stage
timings and the provenance, the effective ``config.toml`` that ``--config`` reruns, the
report's text files), each atomically. The hooks hold the study's own choices:

=============  ==================================================================
``data``       the recordings, split into train / cal / test (:class:`Data`)
``predictor``  the predictor: a :class:`~cpjax.studies.cache.PredictorSpec` from
               ``predictor_spec``, trained or read back by the cache
``calibrate``  the region table (:class:`Calibration`), or None when the episodes
               calibrate per cell (the δ × H sweep)
``episodes``   the controllers on the test episodes; returns the study's results
``figures``    the figures, drawn into the results folder
``report``     the metrics document and the text files (:class:`Report`)
=============  ==================================================================

A study object holds only its config; what a run computes travels between the hooks
as typed values (:class:`Prepared`, the study's results), never as state on the study.

:class:`Study` is generic in what its hooks hand on, ``Study[ConfigT, DataT,
PredictorT, CalT, ResultsT]``: its config, its data (:class:`Data` for the studies on
recordings), its predictor (a :class:`~cpjax.predictors.base.Predictor`, or None where a
study reads cached forecasts), its calibration (:class:`Calibration`, a study's own, or
None when the episodes calibrate per cell) and the results of its episodes. A study
names them once in its base class (``class Scenario1Study(Scenario1Base[Scenario1Config,
Calibration, Scenario1Runs])``) and its hooks are checked against them (mypy).
:class:`TrainedStudy` is the study on :class:`Data` whose predictor is trained on
``data.train`` (or read back) by the cache from its ``predictor_spec``.
"""

from __future__ import annotations

import abc
import contextlib
import dataclasses
import logging
import time
from pathlib import Path
from typing import Any, ClassVar, Generic, Literal, Protocol, TypeVar

import numpy as np

from cpjax import configfile
from cpjax.conformal.table import RegionTable
from cpjax.data.trajectories import Trajectories
from cpjax.io import OutputLock, atomic_write_text
from cpjax.predictors.base import Predictor
from cpjax.provenance import provenance, write_json
from cpjax.studies.cache import PredictorSpec, StudyCache

log = logging.getLogger(__name__)


class StudyConfig(Protocol):
    """What the skeleton reads of a study's config (a frozen dataclass): its fields as a
    dict, for the provenance (``config.toml`` is written from the dataclass itself)."""

    def to_dict(self) -> dict[str, Any]: ...


#: a study's config (``study.config``)
ConfigT = TypeVar("ConfigT", bound=StudyConfig)
#: what the ``data`` hook returns (:class:`Data` for the studies on recordings)
DataT = TypeVar("DataT")
#: the predictor the ``predictor`` hook returns (None: the study reads cached forecasts)
PredictorT = TypeVar("PredictorT")
#: what the ``calibrate`` hook returns (None: the episodes calibrate per cell)
CalT = TypeVar("CalT")
#: what the ``episodes`` hook returns, and ``figures`` and ``report`` read
ResultsT = TypeVar("ResultsT")


class Laps:
    """Wall time of each named stage of a run, logged as it ends when ``progress``.

    with laps("data"):
        ...
    laps.timings  # {"data": 1.23, ...}
    """

    def __init__(self, tag: str, progress: bool):
        self.tag, self.progress = tag, progress
        self.timings: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, name: str):
        start = time.perf_counter()
        yield
        self.timings[name] = round(time.perf_counter() - start, 2)
        if self.progress:
            log.info("[%s] %s: %.1f s", self.tag, name, self.timings[name])


@dataclasses.dataclass(frozen=True)
class Data:
    """A study's recordings: ``train`` fits the predictor, ``cal`` calibrates the regions,
    ``test`` holds one episode per recording (a study that draws its own test scenes,
    the shift study, leaves it unused)."""

    train: Trajectories
    cal: Trajectories
    test: Trajectories


@dataclasses.dataclass(frozen=True)
class Calibration:
    """The calibrated regions.

    Attributes:
      table: the region table C[t, κ] the controllers plan with.
      scores: f32[K, T, H] the calibration scores, where the report draws them (Fig. 2).
      defined: bool[T, H] the cells the calibration recordings cover (with ``scores``).
    """

    table: RegionTable
    scores: np.ndarray | None = None
    defined: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class ScoredCalibration(Calibration):
    """A :class:`Calibration` that keeps its scores f32[K, T, H] and ``defined``
    bool[T, H] (scenario 1's: Fig. 2, the joint table and ACI read them)."""

    scores: np.ndarray
    defined: np.ndarray


@dataclasses.dataclass(frozen=True)
class Prepared(Generic[DataT, PredictorT, CalT]):
    """What the first three stages give the episodes and the report: the ``data`` hook's
    value, the predictor and what the cache says of it, and the calibration."""

    data: DataT
    predictor: PredictorT
    predictor_info: dict[str, Any]  # name, training log, whether read from the cache
    calibration: CalT


@dataclasses.dataclass(frozen=True)
class Report:
    """What a study writes: ``doc`` (the metrics file; the skeleton adds ``timings_s``
    and ``provenance``) and ``texts`` (file name → text, e.g. table.md)."""

    doc: dict[str, Any]
    texts: dict[str, str]


@dataclasses.dataclass(frozen=True)
class Context:
    """Where a run writes and caches, and how it reports progress (handed to the hooks)."""

    out: Path
    cache: StudyCache
    laps: Laps
    progress: bool
    executor: Any = None  # where the episodes run (None: the config's processes)

    def lap(self, name: str) -> contextlib.AbstractContextManager[None]:
        """Time a stage (``with ctx.lap("closed_loop"): ...``)."""
        return self.laps(name)

    def log(self, msg: str, *args: Any) -> None:
        """A progress line, tagged with the study's name (only with ``progress``)."""
        if self.progress:
            log.info("[%s] " + msg, self.laps.tag, *args)


class Study(abc.ABC, Generic[ConfigT, DataT, PredictorT, CalT, ResultsT]):
    """A study: a frozen ``config`` plus the hooks :meth:`run` calls in order.

    Subclasses are frozen dataclasses with one field, ``config``, name the five types
    their hooks hand on (module docstring) in their base class, and set ``name`` (the
    tag of log lines) and, if not "metrics.json", ``metrics_file``.

    ``output`` says what :meth:`run` writes: "folder" (the default: ``out`` is the
    results folder, with the metrics file, ``config.toml``, the report's texts and the
    per-episode records' digests) or "file" (``out`` is the metrics file itself, or
    None to write nothing: the study keeps no cache, records or texts and draws
    nothing; ``cpjax evaluate --out FILE``).
    """

    name: ClassVar[str]
    metrics_file: ClassVar[str] = "metrics.json"
    output: ClassVar[Literal["folder", "file"]] = "folder"
    config: ConfigT

    @property
    @abc.abstractmethod
    def seed(self) -> int | None:
        """The seed the provenance records (None: the study draws nothing at random)."""

    # -- the hooks, in the order run() calls them ---------------------------------------

    @abc.abstractmethod
    def data(self, ctx: Context) -> DataT:
        """The recordings, split."""

    @abc.abstractmethod
    def predictor(self, data: DataT, ctx: Context) -> tuple[PredictorT, dict[str, Any]]:
        """The predictor and what to record of it (its name, training log, ...)."""

    @abc.abstractmethod
    def calibrate(self, predictor: PredictorT, data: DataT) -> CalT:
        """The regions from the calibration data."""

    @abc.abstractmethod
    def episodes(self, prep: Prepared[DataT, PredictorT, CalT], ctx: Context) -> ResultsT:
        """The controllers on the test episodes; the results ``report`` reads."""

    @abc.abstractmethod
    def figures(
        self, prep: Prepared[DataT, PredictorT, CalT], results: ResultsT, ctx: Context
    ) -> None:
        """Draw the figures into ``ctx.out``."""

    @abc.abstractmethod
    def report(
        self, prep: Prepared[DataT, PredictorT, CalT], results: ResultsT, wall_s: float
    ) -> Report:
        """The metrics document and the text files (``wall_s``: the run so far)."""

    # -- the skeleton ---------------------------------------------------------------------

    def run(
        self,
        out: str | Path | None,
        cache_dir: str | Path = "cache",
        *,
        progress: bool = True,
        lock: bool = True,
        executor: Any = None,
    ) -> dict[str, Any]:
        """Run the study; write its results to ``out`` and return the metrics document.

        Args:
          out: the results folder (created); for a study whose ``output`` is "file", the
            metrics file, or None to write nothing. cache_dir: recordings and
            checkpoints (not made by a "file" study).
          progress: log a line per stage (logger "cpjax").
          lock: hold :class:`~cpjax.io.OutputLock` on ``out`` for the run (False when the
            caller already holds it, as the command line does).
          executor: run the episodes on this ``concurrent.futures`` executor (e.g. a
            Dask cluster's, :func:`cpjax.episodes.executors.dask_executor`) instead of the
            config's local processes; the results are the same.
        """
        start = time.perf_counter()
        if self.output == "file":
            path = None if out is None else Path(out)
            return self._run_file(path, cache_dir, progress, lock, start)
        if out is None:
            raise ValueError(f"the {self.name} study writes a results folder: pass its path.")
        out = Path(out)
        with OutputLock(out) if lock else contextlib.nullcontext():
            out.mkdir(parents=True, exist_ok=True)
            ctx = Context(out, StudyCache(cache_dir), Laps(self.name, progress), progress, executor)
            report, wall = self._stages(ctx, start)
            from cpjax.report.record import carried_records, written_records

            # the records of cells read back from an earlier run stay listed beside the
            # ones written now (a resumed study rewrites only the cells it computed)
            records = {
                **report.doc.get("records", {}),  # those the study's own rows list (a sweep)
                **carried_records(out, self.metrics_file),
                **written_records(out),
            }

            doc = {
                **report.doc,
                # {slug: digest} of the cell records written above: the report refuses a
                # record under episodes/ that is not one of them (cpjax.report.record)
                "records": dict(sorted(records.items())),
                **self._stamp(ctx, wall),
            }
            from cpjax.results.schema import read

            read(doc, out / self.metrics_file, old=False)  # every study writes the schema
            # one line: the folder's table.md and report are what people read
            write_json(out / self.metrics_file, doc, indent=None)
            atomic_write_text(out / "config.toml", configfile.dumps(self.config))
            for name, text in report.texts.items():
                atomic_write_text(out / name, text)
        return doc

    def _stages(self, ctx: Context, start: float) -> tuple[Report, float]:
        """The hooks in order, each stage timed; the report and the wall time at it."""
        with ctx.lap("data"):
            data = self.data(ctx)
        with ctx.lap("predictor"):
            predictor, info = self.predictor(data, ctx)
        with ctx.lap("calibration"):
            calibration = self.calibrate(predictor, data)
        prep = Prepared(data, predictor, info, calibration)
        results = self.episodes(prep, ctx)
        with ctx.lap("figures"):
            self.figures(prep, results, ctx)
        wall = time.perf_counter() - start
        return self.report(prep, results, wall), wall

    def _stamp(self, ctx: Context, wall: float) -> dict[str, Any]:
        """What the skeleton adds to every metrics document: the stage timings and the
        provenance (the config, the seed, the wall time)."""
        return {
            "timings_s": ctx.laps.timings,
            "provenance": provenance(self.config.to_dict(), self.seed, wall),
        }

    def _run_file(
        self, path: Path | None, cache_dir: str | Path, progress: bool, lock: bool, start: float
    ) -> dict[str, Any]:
        """:meth:`run` of a study whose results are one metrics file (``path``; None:
        none written): the same stages and document, without records, texts or a
        config file; the lock is on the file."""
        with OutputLock(path, "file") if lock and path is not None else contextlib.nullcontext():
            folder = Path.cwd() if path is None else path.parent
            cache = StudyCache(cache_dir, create=False)
            ctx = Context(folder, cache, Laps(self.name, progress), progress)
            report, wall = self._stages(ctx, start)
            if report.texts:
                raise ValueError(
                    f"the {self.name} study writes one metrics file; its report has texts "
                    f"({', '.join(report.texts)}): make it a folder study."
                )
            doc = {**report.doc, **self._stamp(ctx, wall)}
            from cpjax.results.schema import read

            read(doc, path or Path(self.metrics_file), old=False)
            if path is not None:
                write_json(path, doc)
        return doc


class TrainedStudy(Study[ConfigT, Data, Predictor, CalT, ResultsT]):
    """A study on recordings (:class:`Data`) whose predictor the cache trains on
    ``data.train`` from :meth:`predictor_spec`, or reads back."""

    @abc.abstractmethod
    def predictor_spec(self) -> PredictorSpec:
        """Which predictor to train (or read back)."""

    def predictor(self, data: Data, ctx: Context) -> tuple[Predictor, dict[str, Any]]:
        """The predictor, trained on ``data.train`` or read from the cache."""
        return ctx.cache.predictor(self.predictor_spec(), data.train, ctx.progress)
