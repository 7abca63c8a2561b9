"""The region table C[t, κ] and the calibration sweep that makes it (Lemma 1, Theorem 1)."""

from __future__ import annotations

import dataclasses
import numbers
import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.conformal.quantile import (
    InfiniteRegionsWarning,
    InsufficientCalibrationData,
    Number,
    bonferroni_delta,
    check_delta,
    check_on_infinite,
    check_scores,
    conformal_quantile,
    infinite_message,
    quantile_index,
)
from cpjax.conformal.scores import check_score
from cpjax.data.trajectories import Trajectories
from cpjax.predictors.base import Predictor
from cpjax.predictors.sweep import score_sweep
from cpjax.types import Mode


@dataclasses.dataclass(frozen=True, eq=False)
class RegionTable:
    """Conformal region radii.

    Attributes:
      C: f64[T, H]; C[t, κ-1] = C_{t+κ | t} for mission time t = 0..T-1 and κ = 1..H.
        +∞ where p > K (too little calibration data); NaN where the calibration
        recordings end before τ = t+κ (undefined, never used as a region).
      delta: the overall failure probability δ.
      delta_bar: the per-region level δ̄ (δ/T for Theorem 1).
      K: number of calibration recordings.
      p: the quantile index ⌈(K+1)(1−δ̄)⌉.
      T: mission length used for δ̄.
      score: which nonconformity score ("max" or "joint").
      method: how it was made ("bonferroni", "bonferroni-min-over-t", "joint-...").
      joint: whether one quantile covers all defined cells at once (joint tables of
        cpjax.conformal.joint); Bonferroni tables promise 1 − (#cells)·δ̄ for that.
      K_cell: i64[T, H] per-cell calibration sizes when the scores carried a
        per-recording mask (``table_from_scores(..., mask=)``), else None (every cell
        has K).
    """

    C: np.ndarray
    delta: float
    delta_bar: float
    K: int
    p: int
    T: int
    score: str = "max"
    method: str = "bonferroni"
    joint: bool = False  # True: all defined cells hold jointly with prob. >= 1 - delta
    K_cell: np.ndarray | None = None  # i64[T, H] per-cell calibration size (masked scores)

    @property
    def H(self) -> int:
        return self.C.shape[1]

    @property
    def defined(self) -> np.ndarray:
        """bool[T, H]: cells the calibration data cover."""
        return ~np.isnan(self.C)

    @property
    def finite(self) -> bool:
        return bool(np.isfinite(self.C[self.defined]).all())

    @property
    def has_guarantee(self) -> bool:
        """Whether a theorem covers this table's cells: Theorem 1's Bonferroni table
        (method "bonferroni") or a joint table; not a table whose rows reuse other rows'
        quantiles ("...-min-over-t") nor any other radii (e.g. an ablation)."""
        return self.method == "bonferroni" or (self.joint and self.method.startswith("joint-"))

    def cell_level(self) -> float | None:
        """The level each single region is guaranteed (Lemma 1): 1 − δ̄ for a Bonferroni
        table, 1 − δ for a joint one, None where no theorem gives one."""
        if not self.has_guarantee:
            return None
        return 1.0 - (self.delta if self.joint else self.delta_bar)

    def event_level(self, cells: np.ndarray) -> float | None:
        """The probability a theorem guarantees for "every region in ``cells`` holds".

        Args:
          cells: bool[T, H], the regions of the event (e.g. row 0: all τ at t = 0;
            column 0: the one-step regions).
        Returns:
          * a joint table (``joint``): 1 − δ, when every cell of the event is one of its
            jointly calibrated (defined) cells;
          * a Bonferroni table: 1 − n·δ̄ for n cells (the union bound of Theorem 1), so
            1 − δ for T cells at δ̄ = δ/T and more for fewer cells;
          * None where no theorem gives a level: tables whose rows reuse other t's
            quantiles (``min-over-t``, scenario 2), an event with an undefined cell, or a
            union bound at or below 0.
        """
        cells = np.asarray(cells, bool)
        if cells.shape != self.C.shape:
            raise ValueError(
                f"cells must have the table's shape {self.C.shape}; got {cells.shape}."
            )
        n = int(cells.sum())
        if n == 0 or not self.has_guarantee or not self.defined[cells].all():
            return None
        if self.joint:
            return 1.0 - self.delta
        level = 1.0 - n * self.delta_bar
        return level if level > 0 else None

    def radius(self, t: int, kappa: int) -> float:
        """C_{t+κ|t} for mission step t ∈ [0, T) and horizon step κ ∈ [1, H]."""
        T, H = self.C.shape
        if isinstance(t, bool) or int(t) != t or not 0 <= t < T:
            raise IndexError(f"mission step t={t} is outside the table's [0, {T - 1}].")
        if isinstance(kappa, bool) or int(kappa) != kappa or not 1 <= kappa <= H:
            raise IndexError(f"horizon step kappa={kappa} is outside the table's [1, {H}].")
        return float(self.C[int(t), int(kappa) - 1])

    def min_over_t(self) -> RegionTable:
        """The scenario-2 variant: C_κ = min_t C[t, κ] for every t (over defined cells).

        Note this uses calibration quantiles of other t for each row, which the paper
        motivates empirically (the C_{t+κ|t} are similar across t); it is not covered by
        Theorem 1 as stated.
        """
        C = np.where(self.defined, self.C, np.inf).min(axis=0)
        C = np.where(self.defined.any(axis=0), C, np.nan)
        return dataclasses.replace(
            self, C=np.broadcast_to(C, self.C.shape).copy(), method=self.method + "-min-over-t"
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "C": [[None if np.isnan(c) else float(c) for c in row] for row in self.C],
            "delta": self.delta,
            "delta_bar": self.delta_bar,
            "K": self.K,
            "p": self.p,
            "T": self.T,
            "H": self.H,
            "score": self.score,
            "method": self.method,
            **({} if self.K_cell is None else {"K_cell": self.K_cell.tolist()}),
        }


#: a table's scalars as :func:`table_arrays` writes them (``score`` and ``joint`` only
#: where they are not the defaults, so the files written before them keep their bytes)
TABLE_SCALARS = ("delta", "delta_bar", "K", "p", "T", "method")


def table_arrays(table: RegionTable) -> dict[str, np.ndarray]:
    """A table as .npz members (:func:`table_of_arrays` reads them back): ``C``
    f64[T, H], ``table`` its scalars as JSON and, where set, ``K_cell`` i64[T, H]."""
    import json

    meta = {k: getattr(table, k) for k in TABLE_SCALARS}
    if table.score != "max":
        meta["score"] = table.score
    if table.joint:
        meta["joint"] = True
    out = {"C": np.asarray(table.C, np.float64), "table": np.array(json.dumps(meta))}
    if table.K_cell is not None:
        out["K_cell"] = np.asarray(table.K_cell, np.int64)
    return out


def table_of_arrays(arrays: dict[str, Any]) -> RegionTable:
    """The table :func:`table_arrays` wrote; ``ValueError`` where ``table`` is not a
    RegionTable's scalars."""
    import json

    try:
        meta = json.loads(str(arrays["table"]))
        return RegionTable(C=np.asarray(arrays["C"]), K_cell=arrays.get("K_cell"), **meta)
    except (ValueError, TypeError) as e:
        raise ValueError(f"its table is not a cpjax RegionTable ({e}).") from None


def table_from_scores(
    scores: np.ndarray | jax.Array,
    delta: Number,
    T: int,
    *,
    defined: np.ndarray | None = None,
    mask: np.ndarray | None = None,
    score: str = "max",
    on_infinite: str = "raise",
    prefix: bool = False,
) -> RegionTable:
    """The Bonferroni table from precomputed scores, for any external predictor.

    Args:
      scores: f[K, T_s, H] calibration scores R^{(i)}_{t+κ|t}; must be finite and >= 0
        where they exist (NaN, inf or negative raise ``ValueError``).
      delta: overall failure probability δ; each cell uses δ̄ = δ / T.
      T: the mission length that δ is split over; it must equal the scores' T_s.
        Required: scores for t = 0 only (T_s = 1) of a T-step mission still need
        δ̄ = δ/T, and guessing T_s would make every region too small; pass
        ``prefix=True`` for such scores of the first T_s < T mission steps (the table
        then holds those rows only). T < T_s is always refused (δ split over fewer
        regions than the table holds: the union bound fails).
      defined: optional bool[T_s, H] of cells the data cover; others become NaN.
      mask: optional bool[K, T_s, H], False where recording k does not reach the cell
        (e.g. a pedestrian leaves before the horizon ends); those scores are ignored
        (any value) and each cell gets its own calibration size ``K_cell``. Valid only
        if the missingness does not depend on the score.
      score: the name of the score, recorded in the table.
      on_infinite: "raise" (default; the message gives the K needed) or "warn"
        (continue with C = +∞ where p > K, with an ``InfiniteRegionsWarning``).
    """
    if not hasattr(scores, "shape"):
        scores = np.asarray(scores)
    if scores.ndim != 3:
        raise ValueError(
            f"scores must have shape [K, T, H] (recordings, mission steps, horizon); got "
            f"{scores.shape}."
        )
    if scores.shape[0] == 0:
        raise ValueError("scores hold no calibration recording (K = 0).")
    if T is None:
        raise ValueError(
            "T (the mission length δ is split over) is required: scores for t = 0 only "
            "would otherwise get δ̄ = δ and too small regions."
        )
    if isinstance(T, bool) or not isinstance(T, numbers.Integral) or T < 1:
        raise ValueError(f"T must be a positive integer (the mission length); got {T!r}.")
    T_s = scores.shape[1]
    if T < T_s or (T > T_s and not prefix):
        raise ValueError(
            f"T={T} differs from the scores' mission steps T_s={T_s} (scores have shape "
            f"{tuple(scores.shape)} = [K, T, H]): "
            + (
                f"δ would be split over {T} regions per horizon step while the table holds "
                f"{T_s} rows, so the union bound fails; pass the scores of t < {T} only, "
                f"scores[:, :{T}]."
                if T < T_s
                else f"pass prefix=True if the scores cover only the first {T_s} of {T} "
                "mission steps (δ̄ = δ/T still), else T = scores.shape[1]."
            )
        )
    if mask is not None:
        return _masked_table(scores, mask, delta, T, defined, score, on_infinite)
    return _table(scores, 0, delta, T, defined, score, on_infinite)


def _masked_table(scores, mask, delta, T, defined, score, on_infinite) -> RegionTable:
    """As :func:`_table`, with per-recording masks: per-cell K (see ``masked_quantile``)."""
    check_score(score)
    host = np.asarray(scores)
    m = np.asarray(mask)
    if m.dtype != bool or m.shape != host.shape:
        raise ValueError(f"mask must be bool[K, T, H] = bool{list(host.shape)}; got {m.shape}.")
    dbar = bonferroni_delta(check_delta(delta), T)
    check_scores(host, "calibration scores", m)
    C = np.asarray(
        conformal_quantile(host, dbar, on_infinite=on_infinite, mask=m), dtype=np.float64
    )
    return _region_table(C, delta, dbar, host.shape[0], T, score, defined, K_cell=m.sum(axis=0))


def _region_table(C, delta, dbar, K, T, score, defined, **extra) -> RegionTable:
    """The RegionTable of quantiles C f64[T, H], NaN where ``defined`` is False."""
    if defined is not None:
        C = np.where(defined, C, np.nan)
    return RegionTable(
        C=C,
        delta=float(delta),
        delta_bar=float(dbar),
        K=K,
        p=quantile_index(K, dbar),
        T=int(T),
        score=score,
        **extra,
    )


def _table(scores, axis, delta, T, defined, score, on_infinite, check_all=False) -> RegionTable:
    """Shared core: ``scores`` holds recordings on ``axis`` (0, or -1 when cells-major).

    ``check_all``: the undefined cells hold zeros (our own sweep), so validate the whole
    array rather than masking it first.
    """
    check_score(score)
    check_on_infinite(on_infinite)
    shape = list(scores.shape)
    K = shape.pop(axis)
    dbar = bonferroni_delta(check_delta(delta), T)
    host = np.asarray(scores)
    where = "" if axis == 0 else f" (recordings on axis {axis})"
    check_scores(
        host,
        "calibration scores" + where,
        None if defined is None or check_all else np.expand_dims(defined, axis),
    )
    p = quantile_index(K, dbar)
    if p > K and on_infinite == "raise":
        raise InsufficientCalibrationData(
            infinite_message(K, dbar, f" (δ={float(delta):g} over T={T})")
        )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InfiniteRegionsWarning)  # warned once, below
        C = np.asarray(
            conformal_quantile(host, dbar, on_infinite="warn", axis=axis), dtype=np.float64
        )
    if p > K:
        warnings.warn(
            infinite_message(K, dbar, f" (δ={float(delta):g} over T={T})")
            + " Continuing with C = +inf everywhere, as asked (on_infinite='warn'): every "
            "region is vacuous and the planner cannot avoid it.",
            InfiniteRegionsWarning,
            stacklevel=3,
        )
    return _region_table(C, delta, dbar, K, T, score, defined)


def check_horizon(H: int, T: int, what: str = "H") -> int:
    """Refuse a horizon H outside 1..T: the planner looks at most T − t ≤ T steps ahead,
    so a table's cells past T are never used, and an H > T would be cut to T without a
    word (a sweep row labelled H = 30 holding the H = 20 results)."""
    if isinstance(H, bool) or not isinstance(H, numbers.Integral) or not 1 <= H <= T:
        beyond = not isinstance(H, bool) and isinstance(H, numbers.Real) and H > T
        raise ValueError(
            f"{what} must be an integer in 1..T={T}; got {H!r}."
            + (
                " The planner looks at most T steps ahead, so a horizon beyond the mission "
                f"is never used (it used to be cut to T without a word): pass {what} <= {T}."
                if beyond
                else ""
            )
        )
    return int(H)


def calibration_scores(
    predictor: Predictor, traj: Trajectories, T: int, H: int, score: str = "max"
) -> tuple[jax.Array, np.ndarray]:
    """Scores R[k, t, κ-1] = R^{(k)}_{t+κ|t} for all recordings, t < T and κ <= H.

    Returns ``(scores f32[K, T, H], defined bool[T, H])``; undefined cells (τ past the
    end of the recordings) hold 0. One jitted sweep
    (:func:`cpjax.predictors.sweep.score_sweep`).
    """
    R, defined = score_sweep(predictor, traj, T, H, score)
    return jnp.moveaxis(R, -1, 0), defined


def calibrate(
    predictor: Predictor,
    cal: Trajectories,
    delta: Number,
    T: int,
    H: int | None = None,
    *,
    score: str = "max",
    on_infinite: str = "raise",
) -> RegionTable:
    """The table C[t, κ] of Theorem 1 from a calibration set, in one jitted sweep.

    Args:
      predictor: any :class:`~cpjax.predictors.Predictor`.
      cal: the calibration recordings (K of them; mission step 0 at ``cal.t0``).
      delta: overall failure probability δ ∈ (0, 1); cells use δ̄ = δ/T.
      T: mission length.
      H: prediction horizon (default T).
      score: "max" (per-agent regions, the default) or "joint".
      on_infinite: "raise" (default: K < min_calibration_size(δ, T) is an error naming
        the K needed) or "warn" (continue with C = +∞, with an InfiniteRegionsWarning).
    """
    H = T if H is None else H
    check_delta(delta)
    check_horizon(H, T)
    R2, defined = score_sweep(predictor, cal, T, H, score, squared=True)
    table = _table(R2, -1, delta, T, defined, score, on_infinite, check_all=True)
    C = np.sqrt(table.C.astype(np.float32)).astype(np.float64)  # sqrt in f32, as the scores
    return dataclasses.replace(table, C=C)


def regions_used(table: RegionTable, mode: str, H: int | None = None) -> np.ndarray:
    """The radii a controller plans with: C_{τ|0}, τ = 1..T (open loop), or every
    C_{t+κ|t} with κ ≤ min(H, T − t) (closed loop; H defaults to the table's)."""
    return table.C[planned_cells(table, mode, H)]


def planned_cells(table: RegionTable, mode: str, H: int | None = None) -> np.ndarray:
    """bool[T, H]: the cells whose radii a controller plans with (the mask behind
    :func:`regions_used`)."""
    T = min(table.T, table.C.shape[0])
    cells = np.zeros(table.C.shape, bool)
    if mode == Mode.OPEN:
        cells[0, :T] = True
        return cells
    H = table.H if not H else min(int(H), table.H)
    t, k = np.meshgrid(np.arange(table.C.shape[0]), np.arange(table.H), indexing="ij")
    return k < np.minimum(H, T - t)
