"""Empirical coverage of a region table on test data (Theorem 1, eqs. thm1_1 / thm1_2)."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import numpy as np

from cpjax.conformal.quantile import check_scores
from cpjax.conformal.table import RegionTable, calibration_scores
from cpjax.data.trajectories import Trajectories
from cpjax.predictors.base import Predictor
from cpjax.stats import clopper_pearson


class _Estimate:
    """Shared by the estimates: an interval, the guaranteed level (None where no theorem
    gives one), and whether the data are consistent with it."""

    guaranteed: float | None

    @property
    def interval(self) -> tuple[float, float]:
        raise NotImplementedError

    @property
    def consistent(self) -> bool | None:
        """True unless the data refute the guarantee: the interval's top reaches it.
        None where no theorem gives a level (``guaranteed`` is None)."""
        if self.guaranteed is None:
            return None
        return self.interval[1] >= self.guaranteed

    def _fields(self) -> dict[str, Any]:
        raise NotImplementedError

    def to_dict(self) -> dict[str, Any]:
        lo, hi = self.interval
        return {
            **self._fields(),
            "ci95": [lo, hi],
            "guaranteed": self.guaranteed,
            "consistent": self.consistent,
        }


@dataclasses.dataclass(frozen=True)
class RateEstimate(_Estimate):
    """covered / total with a Clopper–Pearson interval, beside the guaranteed level."""

    covered: int
    total: int
    guaranteed: float | None
    level: float = 0.95

    @property
    def rate(self) -> float:
        return self.covered / self.total if self.total else float("nan")

    @property
    def interval(self) -> tuple[float, float]:
        return clopper_pearson(self.covered, self.total, self.level)

    def _fields(self) -> dict[str, Any]:
        return {"covered": self.covered, "total": self.total, "rate": self.rate}

    def __str__(self) -> str:
        lo, hi = self.interval
        g = "no guarantee" if self.guaranteed is None else f"guaranteed >= {self.guaranteed:.4f}"
        return f"{self.covered}/{self.total} = {self.rate:.4f} [{lo:.4f}, {hi:.4f}] ({g})"


@dataclasses.dataclass(frozen=True)
class MeanEstimate(_Estimate):
    """A mean over independent units (test recordings) with a normal 95 % interval.

    Used for the pooled marginal coverage: the cells of one recording are correlated, so
    the recording, not the cell, is the independent unit.
    """

    mean: float
    sem: float
    n: int
    guaranteed: float | None

    @property
    def interval(self) -> tuple[float, float]:
        return self.mean - 1.96 * self.sem, self.mean + 1.96 * self.sem

    def _fields(self) -> dict[str, Any]:
        return {"mean": self.mean, "sem": self.sem, "n": self.n}

    def __str__(self) -> str:
        lo, hi = self.interval
        g = "no guarantee" if self.guaranteed is None else f"guaranteed >= {self.guaranteed:.5f}"
        return f"{self.mean:.5f} [{lo:.5f}, {hi:.5f}] over {self.n} recordings ({g})"


@dataclasses.dataclass(frozen=True, eq=False)
class CoverageReport:
    """Coverage of a table on M test recordings.

    The guarantees are over the draw of calibration *and* test data. The intervals here
    cover the test sampling only, conditional on the one calibration set used; a fresh
    calibration set moves each cell's conditional coverage by about sqrt(δ̄(1−δ̄)/K). To
    test a guarantee, repeat over calibration splits (see tests/test_table.py).

    Each estimate's ``guaranteed`` is :meth:`RegionTable.event_level` of its cells: a
    Bonferroni table gives an event of n cells 1 − n·δ̄ (1 − δ for T cells; a table with
    H < T covers only τ ≤ H at t = 0, guaranteed 1 − H·δ̄), a joint table 1 − δ, and a
    table that reuses other rows' quantiles (min over t) None: no theorem gives a level.

    Attributes:
      joint_t0: all τ-step regions at t = 0 hold (eq. thm1_1), τ = 1..min(H, T).
      one_step: all one-step regions C_{t+1|t}, t = 0..T-1, hold (eq. thm1_2).
      joint_all: every defined cell holds at once (the claim of a joint table over all
        cells; Bonferroni tables promise only 1 − (#cells)·δ̄ for it).
      marginal: the mean over defined (t, κ) cells and test recordings; guaranteed 1−δ̄
        (``RegionTable.cell_level``; None where no theorem covers the table)
        for each cell. Its interval takes the recording as the independent unit.
      marginal_covered, marginal_total: i64[T, H] per-cell counts.
      marginal_upper: 1−δ̄+1/(K+1), the upper end of the exact marginal coverage for
        continuous (tie-free) scores.
    """

    joint_t0: RateEstimate
    one_step: RateEstimate
    joint_all: RateEstimate
    marginal: MeanEstimate
    marginal_covered: np.ndarray
    marginal_total: np.ndarray
    marginal_upper: float

    @property
    def marginal_rate(self) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.marginal_covered / self.marginal_total

    def to_dict(self) -> dict[str, Any]:
        return {
            "joint_t0": self.joint_t0.to_dict(),
            "one_step": self.one_step.to_dict(),
            "joint_all": self.joint_all.to_dict(),
            "marginal_pooled": self.marginal.to_dict(),
            "marginal_upper": self.marginal_upper,
            "marginal_rate": [
                [None if np.isnan(r) else float(r) for r in row] for row in self.marginal_rate
            ],
        }

    def summary(self) -> str:
        return (
            f"joint over τ at t=0 : {self.joint_t0}\n"
            f"joint one-step      : {self.one_step}\n"
            f"joint all cells     : {self.joint_all}\n"
            f"marginal (pooled)   : {self.marginal}"
        )


def coverage_from_scores(
    table: RegionTable, scores: np.ndarray | jax.Array, mask: np.ndarray | None = None
) -> CoverageReport:
    """Coverage of ``table`` by test scores f[M, T, H] (same T, H and score as the table).

    Scores must be finite and non-negative on the table's defined cells (NaN, inf or
    negative raise ``ValueError``). ``mask`` (optional bool[M, T, H]) marks the cells
    each test recording reaches: missing cells are ignored (any value), the joint events
    are over the cells a recording reaches, and the per-cell counts over the recordings
    that reach the cell.
    """
    R = np.asarray(scores)
    if R.ndim != 3 or R.shape[1:] != table.C.shape:
        raise ValueError(
            f"test scores must have shape [M, T, H] = [M, {table.C.shape[0]}, "
            f"{table.C.shape[1]}] to match the table; got {R.shape}."
        )
    if R.shape[0] == 0:
        raise ValueError("no test recordings (M = 0).")
    if mask is not None:
        return _masked_coverage(table, R, mask)
    check_scores(R, "test scores", table.defined[None])
    defined = table.defined
    inside = R <= np.where(defined, table.C, np.inf)[None]  # [M, T, H]
    M = R.shape[0]
    T, H = table.C.shape
    n_tau = min(H, table.T)
    j0 = defined[0, :n_tau]
    joint_t0 = inside[:, 0, :n_tau][:, j0].all(axis=1)
    steps = defined[:, 0]
    one_step = inside[:, :, 0][:, steps].all(axis=1)
    all_cells = inside[:, defined].all(axis=1)
    # the level each event is guaranteed (None where no theorem gives one)
    cells_t0 = np.zeros_like(defined)
    cells_t0[0, :n_tau] = True
    cells_one = np.zeros_like(defined)
    cells_one[:, 0] = True
    g_t0, g_one, g_all = (table.event_level(c) for c in (cells_t0, cells_one, defined))
    mc = np.where(defined, inside.sum(axis=0), 0)
    mt = np.where(defined, M, 0)
    per_rec = inside[:, defined].mean(axis=1) if defined.any() else np.ones(M)
    sem = float(per_rec.std(ddof=1) / np.sqrt(M)) if M > 1 else float("inf")
    return CoverageReport(
        joint_t0=RateEstimate(int(joint_t0.sum()), M, g_t0),
        one_step=RateEstimate(int(one_step.sum()), M, g_one),
        joint_all=RateEstimate(int(all_cells.sum()), M, g_all),
        marginal=MeanEstimate(float(per_rec.mean()), sem, M, table.cell_level()),
        marginal_covered=mc,
        marginal_total=mt,
        marginal_upper=1 - table.delta_bar + 1 / (table.K + 1),
    )


def _masked_coverage(table: RegionTable, R: np.ndarray, mask: np.ndarray) -> CoverageReport:
    """:func:`coverage_from_scores` with a per-recording mask: a missing cell counts as
    covered in the joint events (it is not part of that recording's event) and is left
    out of the per-cell and per-recording marginal counts."""
    m = np.asarray(mask)
    if m.dtype != bool or m.shape != R.shape:
        raise ValueError(f"mask must be bool[M, T, H] = bool{list(R.shape)}; got {m.shape}.")
    defined = table.defined
    check_scores(R, "test scores", m & defined[None])
    report = coverage_from_scores(table, np.where(m, R, 0.0))  # C >= 0: missing = inside
    inside = (R <= np.where(defined, table.C, np.inf)[None]) & m
    present = m & defined[None]
    n_rec = present.sum(axis=(1, 2))
    used = n_rec > 0
    per_rec = inside.sum(axis=(1, 2))[used] / n_rec[used]
    M = int(used.sum())
    sem = float(per_rec.std(ddof=1) / np.sqrt(M)) if M > 1 else float("inf")
    mean = float(per_rec.mean()) if M else float("nan")
    K_min = table.K if table.K_cell is None else int(table.K_cell[defined].min())
    return dataclasses.replace(
        report,
        marginal=MeanEstimate(mean, sem, M, table.cell_level()),
        marginal_covered=np.where(defined, inside.sum(axis=0), 0),
        marginal_total=np.where(defined, m.sum(axis=0), 0),
        marginal_upper=1 - table.delta_bar + 1 / (K_min + 1),
    )


def evaluate_coverage(
    predictor: Predictor, table: RegionTable, test: Trajectories
) -> CoverageReport:
    """Predict on ``test`` with the same sweep and report coverage of ``table``."""
    T, H = table.C.shape
    scores, _ = calibration_scores(predictor, test, T, H, table.score)
    return coverage_from_scores(table, scores)
