"""What a study saves for its report to drill into: per-episode numbers of one cell and
the figures of its worst episodes.

A study calls :func:`record_cell` once per cell (a controller, a (δ, H, mode) of a sweep,
a (level, controller) of the shift study) after its episodes ran. It writes, under the
results folder's ``episodes/``:

* ``<slug>.npz`` (compressed, no pickle, about 10 KB for 500 episodes): the cell's label
  (JSON), and per episode f32/bool[B]: ``cost`` (J), ``margin`` (the smallest continuous
  margin, m), ``margin_at_samples``, ``closest_step`` (the interval τ−1 of the smallest
  margin, −1 where none is finite), ``violated``, ``violated_at_samples``, ``fallback``,
  ``slack``, ``goal_reached``, ``in_event`` (inside the coverage event its theorem rests
  on); for the ``worst`` episodes by margin their indices and whole margin timelines
  f32[n, T]; and ``figures``, a JSON list of the files drawn for them;
* ``digest``: :func:`cpjax.io.npz_digest` of the other arrays; the study's metrics hold
  it too (``records`` in metrics.json, ``record`` in a sweep row), and the report refuses
  a record whose digest, or whose numbers (:func:`record_differences`), disagree with
  them, naming the file;
* when a :class:`~cpjax.plots.figures.Scene` is given, ``<slug>_e<k>.png`` for each of
  the worst episodes (the scene at its closest approach) and ``<slug>_e<k>.gif`` for the
  worst one.

The report (:mod:`cpjax.report.study`) matches a record to its cell by the slug: each
cell of a study's metrics.json names its record (``record``: :func:`cell_slug` of the
label the study recorded it with, ``{"controller": key}`` for scenarios 1 and 2,
``{"mode", "delta", "H"}`` for a sweep cell, ``{"level", "controller"}`` for a shift
cell; :mod:`cpjax.results.schema`).
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cpjax.io import DIGEST_KEY, atomic_save_npz, npz_digest, read_npz

if TYPE_CHECKING:
    from cpjax.conformal.table import RegionTable
    from cpjax.episodes.result import BatchResult
    from cpjax.plots.figures import Scene

RECORDS_DIR = "episodes"
WORST = 3  # episodes drawn per cell


def label_json(label: Mapping[str, Any]) -> str:
    """The canonical text of a cell's label (the key records are matched by)."""
    return json.dumps(dict(label), sort_keys=True, ensure_ascii=False)


def cell_slug(label: Mapping[str, Any]) -> str:
    """A file-name-safe name for a cell: its label's values, and a short hash of the
    label so that two labels never share a name."""
    text = "_".join(f"{k}-{v}" for k, v in sorted(dict(label).items()))
    text = re.sub(r"[^A-Za-z0-9.]+", "-", text).strip("-")[:60]
    digest = hashlib.sha1(label_json(label).encode()).hexdigest()[:6]
    return f"{text}_{digest}"


def worst_episodes(margin: np.ndarray, n: int) -> np.ndarray:
    """The indices of the ``n`` episodes with the smallest finite margin, smallest first
    (ties by index)."""
    order = np.argsort(np.where(np.isfinite(margin), margin, np.inf), kind="stable")
    return order[np.isfinite(margin[order])][:n]


def episode_arrays(result: BatchResult, table: RegionTable) -> dict[str, np.ndarray]:
    """The per-episode arrays of one cell (see the module docstring) from its
    BatchResult and the RegionTable it planned with."""
    from cpjax.episodes.metrics import event_cells

    mc = np.asarray(result.margin_cont, np.float64)
    finite = np.isfinite(mc)
    closest = np.where(
        finite.any(axis=1), np.argmin(np.where(finite, mc, np.inf), axis=1), -1
    ).astype(np.int16)
    return {
        "cost": np.asarray(result.cost, np.float32),
        "margin": mc.min(axis=1, initial=np.inf).astype(np.float32),
        "margin_at_samples": np.asarray(result.margin)
        .min(axis=1, initial=np.inf)
        .astype(np.float32),
        "closest_step": closest,
        "violated": np.asarray(result.violated),
        "violated_at_samples": np.asarray(result.violated_at_samples),
        "fallback": np.asarray(result.failed),
        "slack": np.asarray(result.slack_solves().any(axis=1)),
        "goal_reached": np.asarray(result.goal_reached),
        "in_event": np.asarray(result.covered[:, event_cells(table, result.mode)].all(axis=1)),
    }


def record_cell(
    out: str | Path,
    label: Mapping[str, Any],
    result: BatchResult,
    table: RegionTable,
    scene: Scene | None = None,
    worst: int = WORST,
    gif: bool = True,
    gif_dpi: int = 64,
) -> Path:
    """Save one cell's per-episode numbers (and, with a ``scene``, the figures of its
    ``worst`` episodes by margin) under ``out/episodes/``; returns the npz's path. The
    cell's drawings from an earlier run into the same folder are removed.

    Args:
      out: the study's results folder.
      label: the cell's label, as the report reads it (module docstring).
      result: the cell's BatchResult; table: the RegionTable it planned with.
      scene: a :class:`cpjax.plots.figures.Scene` of the same episodes (its ``table``
        the same), or None for numbers only.
      worst: how many of the worst episodes to keep timelines (and figures) of.
      gif: also animate the worst episode; gif_dpi: its resolution.
    """
    folder = Path(out) / RECORDS_DIR
    folder.mkdir(parents=True, exist_ok=True)
    slug = cell_slug(label)
    arrays = episode_arrays(result, table)
    picked = worst_episodes(arrays["margin"], worst)
    figures = []
    if scene is not None:
        from cpjax.plots import figures as figs

        for rank, e in enumerate(picked):
            png = f"{slug}_e{int(e)}.png"
            figs.episode_snapshot(scene, result, int(e), folder / png)
            anim = f"{slug}_e{int(e)}.gif" if gif and rank == 0 else ""
            if anim:
                figs.episode_animation(scene, result, int(e), folder / anim, dpi=gif_dpi)
            figures.append({"episode": int(e), "png": png, "gif": anim})
    # an earlier run's drawings of this cell (other worst episodes) would stay behind
    kept = {f[k] for f in figures for k in ("png", "gif") if f[k]}
    for old in [*folder.glob(f"{slug}_e*.png"), *folder.glob(f"{slug}_e*.gif")]:
        if old.name not in kept:
            old.unlink()
    dt = float(scene.test.dt) if scene is not None else float("nan")
    path = folder / f"{slug}.npz"
    members = dict(
        label=np.array(label_json(label)),
        mode=np.array(result.mode),
        eps=np.float64(result.eps),
        dt=np.float64(dt),
        worst=picked.astype(np.int32),
        worst_margin=np.asarray(result.margin_cont, np.float32)[picked],
        worst_margin_at_samples=np.asarray(result.margin, np.float32)[picked],
        figures=np.array(json.dumps(figures)),
        **arrays,
    )
    digest = npz_digest(members)
    atomic_save_npz(path, **members, digest=np.array(digest))
    _WRITTEN.setdefault(_key(out), {})[slug] = digest
    return path


_WRITTEN: dict[str, dict[str, str]] = {}  # results folder -> {slug: digest} written here


def _key(out: str | Path) -> str:
    return str(Path(out).resolve())


def written_records(out: str | Path) -> dict[str, str]:
    """The records this process wrote under ``out`` since the last call, {slug: digest}:
    what a study's metrics.json holds as ``records`` (:meth:`cpjax.studies.base.Study.run`)."""
    return dict(sorted(_WRITTEN.pop(_key(out), {}).items()))


def carried_records(out: str | Path, metrics_file: str) -> dict[str, str]:
    """The records an earlier run of a resumable study listed in ``out/metrics_file``
    whose files are still there with the digest it listed, {slug: digest}: a resumed run
    reads those cells back rather than rewriting their records, and must go on listing
    them (the report refuses a record its metrics do not list)."""
    from cpjax.io import read_json

    path = Path(out) / metrics_file
    if not path.exists():
        return {}
    try:
        old = read_json(path, "a study's metrics").get("records") or {}
    except (ValueError, OSError, AttributeError):
        return {}  # unreadable or of another layout: nothing is carried
    keep = {}
    for slug, digest in old.items():
        f = Path(out) / RECORDS_DIR / f"{slug}.npz"
        if not f.exists():
            continue
        try:
            rec = read_npz(f, (DIGEST_KEY,), "a cell record of cpjax.report.record")
        except (ValueError, OSError):
            continue
        if str(rec[DIGEST_KEY]) == digest:
            keep[slug] = digest
    return keep


def record_ref(out: str | Path, path: str | Path) -> dict[str, str]:
    """{"file", "digest"} of a record under ``out``: what a sweep row holds as ``record``."""
    rec = read_npz(path, (DIGEST_KEY,), "a cell record of cpjax.report.record")
    return {
        "file": Path(path).relative_to(Path(out)).as_posix(),
        "digest": str(rec[DIGEST_KEY]),
    }


#: record arrays and the metrics they must reproduce: (metrics path, how to recount)
def _count(name):
    return lambda rec: int(np.asarray(rec[name]).sum())


def _finite_min(name):
    def f(rec):
        v = np.asarray(rec[name], np.float64)
        v = v[np.isfinite(v)]
        return float(v.min()) if v.size else None

    return f


_RECOUNTS = [
    (("episodes",), lambda rec: int(np.asarray(rec["cost"]).size)),
    (("violations", "count"), _count("violated")),
    (("violations_at_samples", "count"), _count("violated_at_samples")),
    (("episodes_with_fallback", "count"), _count("fallback")),
    (("episodes_with_slack", "count"), _count("slack")),
    (("goal_reached", "count"), _count("goal_reached")),
    (("min_margin", "continuous"), _finite_min("margin")),
    (("min_margin", "at_samples"), _finite_min("margin_at_samples")),
    (("cost", "all", "mean"), lambda rec: float(np.mean(np.asarray(rec["cost"], np.float64)))),
]


def record_differences(rec: Mapping[str, Any], metrics: Mapping[str, Any]) -> list[str]:
    """What a cell's per-episode arrays (a record, or :func:`episode_arrays` of a
    BatchResult) recount differently from the cell's metrics: episodes, violations (and
    at samples), fallback, slack and goal episodes, the smallest margins and the mean
    cost (to the records' f32 precision). Empty when they agree."""
    out = []
    for keys, recount in _RECOUNTS:
        want: Any = metrics
        for k in keys:
            want = want.get(k) if isinstance(want, Mapping) else None
        if want is None and keys[0] != "min_margin":
            continue  # a metric this row does not hold (an older cpjax)
        have = recount(rec)
        name = ".".join(keys)
        if isinstance(have, int) or have is None or want is None:
            if have != want:
                out.append(f"{name} {have} (the row's {want})")
        elif not np.isclose(have, float(want), rtol=1e-5, atol=1e-5):
            out.append(f"{name} {have:.6g} (the row's {float(want):.6g})")
    return out


#: ``expected`` of :func:`check_record` for a record the results list no digest for
NOT_LISTED = ""


def check_record(
    rec: Mapping[str, Any], metrics: Mapping[str, Any], expected: str | None, where: str
) -> None:
    """Refuse a record that is not the one its cell's metrics were computed from.

    ``rec`` is one of :func:`read_records`. Its own ``digest`` must match its arrays,
    ``expected`` (the digest ``where``, the
    study's metrics file, holds for it; None: the results predate digests, and only
    the numbers are checked; :data:`NOT_LISTED`: the results list none for this cell,
    though they list the records their run wrote) must match too, and
    :func:`record_differences` must be empty. Raises ``ValueError`` naming the file
    and what differs."""
    problems = []
    own, actual = rec.get("digest"), rec.get("digest_actual")
    if own is not None and own != actual:
        problems.append(f"its arrays no longer match the digest it carries ({own} → {actual})")
    if expected == NOT_LISTED:
        problems.append(f"{where} lists no record for this cell (the run did not write it)")
    elif expected is not None and own != expected:
        problems.append(f"its digest {own} is not the {expected} that {where} holds for it")
    problems += record_differences(rec, metrics)
    if problems:
        raise ValueError(
            f"{rec['path']} does not belong to the results beside it: {'; '.join(problems)}. It "
            "was edited or left by another run; delete it (the report then draws that "
            "cell without its episodes) or rerun the study."
        )


def read_records(results_dir: str | Path) -> dict[str, dict[str, Any]]:
    """Every record under ``results_dir/episodes/``, keyed by its label's text
    (:func:`label_json`): the arrays, ``figures`` (a list of dicts), ``folder``, ``path``,
    ``digest`` (the one it carries; None in records written before digests) and
    ``digest_actual`` (of its arrays as read). Unreadable files, or ones lacking a
    record's arrays, raise ``ValueError`` naming the file (:func:`cpjax.io.read_npz`)."""
    folder = Path(results_dir) / RECORDS_DIR
    out: dict[str, dict[str, Any]] = {}
    for path in sorted(folder.glob("*.npz")):
        rec: dict[str, Any] = read_npz(path, REQUIRED, "a cell record of cpjax.report.record")
        actual = npz_digest(rec)
        try:
            label = json.loads(str(rec.pop("label")))
            rec["figures"] = json.loads(str(rec["figures"]))
        except ValueError as e:
            raise ValueError(f"{path}: not a cell record of cpjax.report.record ({e}).") from e
        rec["folder"] = folder
        rec["mode"] = str(rec["mode"])
        rec["path"] = path
        rec["digest"] = str(rec[DIGEST_KEY]) if DIGEST_KEY in rec else None  # None: older
        rec["digest_actual"] = actual  # of the arrays as read
        out[label_json(label)] = rec
    return out


#: the arrays a record must hold (:func:`record_cell`)
REQUIRED = ("label", "mode", "figures", "worst", "worst_margin", "cost", "margin",
            "margin_at_samples", "violated", "violated_at_samples", "fallback", "slack",
            "goal_reached")  # fmt: skip
