"""A study's results folder read into one shape the report draws from: its cells (label,
metrics, per-episode records where the study saved them), region tables, figures,
config and provenance.

Every study writes one schema (:mod:`cpjax.results.schema`, ``cpjax.metrics/1``): the
cells with their keys, labels and :class:`~cpjax.episodes.metrics.Metrics`, the region
maps and the summary lines. This module reads that document alone; a folder of an
older cpjax is read through the schema's one migration (:func:`cpjax.results.schema.upgrade`,
and a δ × H sweep's JSON lines through :func:`~cpjax.results.schema.sweep_document`),
and a file it cannot read is refused naming the file.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import subprocess
from pathlib import Path
from typing import Any

import numpy as np

from cpjax.episodes.metrics import Metrics
from cpjax.report.record import NOT_LISTED, cell_slug, check_record, read_records
from cpjax.results import schema

log = logging.getLogger(__name__)

FIGURES = {
    "fig3_snapshots.png": "The figure episode under the closed loop (top) and the open loop "
    "(bottom), as the paper's Fig. 3.",
    "fig5_snapshots.png": "The figure episode at the intersection, as the paper's Fig. 5.",
    "episode.gif": "The figure episode under the closed loop, one frame per step.",
    "fig2_scores.png": "Calibration scores R_{τ|t} with the regions C for several T (the "
    "paper's Fig. 2).",
    "shift.png": "Coverage and violations per shift level (the study's own figure).",
    "adaptive.png": "Violation rate, one-step miscoverage of the radii used and cost per "
    "region policy across the test conditions (the study's own figure).",
    "radius_vs_horizon.png": "Radii against the horizon (the study's own figure): the "
    "regions study's Bonferroni and joint regions, C_{τ|0} against τ and the one-step "
    "C_{t+1|t} against t; the ETH/UCY study's C_{τ|0} per benchmark and predictor, "
    "exchangeable (solid) and shifted (dotted).",
    "aci.png": "Per-τ miscoverage under the shift: the fixed Bonferroni regions against ACI, "
    "and the target δ/T (the regions study's own figure).",
}


@dataclasses.dataclass
class Cell:
    """One cell of a study: label (its keys, the coordinates), name (display),
    metrics (:class:`~cpjax.episodes.metrics.Metrics`), records (per-episode arrays of
    :func:`cpjax.report.record.record_cell`, or None where the study saved none) and
    the slug of its record file (``record``: None where the study names none)."""

    label: dict[str, Any]
    name: str
    metrics: Metrics
    records: dict[str, Any] | None = None
    record: str | None = None

    @property
    def slug(self) -> str:
        return self.record or cell_slug(self.label)

    @property
    def delta(self) -> float:
        return self.metrics.delta

    @property
    def verdict(self) -> str:
        return self.metrics.verdict.text


@dataclasses.dataclass
class RegionMap:
    """A table of radii to draw as a heat map: C f64[rows, cols] (NaN: undefined), the
    axes' names and the rows' tick labels."""

    title: str
    C: np.ndarray
    row_name: str
    col_name: str
    row_ticks: list[str]
    note: str = ""


@dataclasses.dataclass
class Study:
    kind: str
    title: str
    folder: Path
    cells: list[Cell]
    regions: list[RegionMap]
    figures: list[tuple[Path, str]]
    config_text: str | None
    provenance: dict[str, Any]
    notes_md: str | None
    summary: list[str]
    paper: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def recorded(self) -> bool:
        return any(c.records is not None for c in self.cells)


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text ({e}).") from None


def _figures(folder: Path) -> list[tuple[Path, str]]:
    """The folder's PNGs and GIFs: the known figures first, in FIGURES' order."""
    known = list(FIGURES)
    found = sorted(
        (p for p in folder.iterdir() if p.suffix in (".png", ".gif")),
        key=lambda p: (known.index(p.name) if p.name in known else len(known), p.name),
    )
    return [(p, FIGURES.get(p.name, p.stem.replace("_", " "))) for p in found]


def load(results_dir: str | Path) -> Study:
    """Read a results folder (module docstring); raises ValueError naming the folder or
    the file when it holds no study's results, or results this cpjax cannot read."""
    folder = Path(results_dir)
    if not folder.is_dir():
        raise FileNotFoundError(f"results folder {folder} does not exist.")
    metrics = folder / schema.METRICS_FILE
    where = metrics if metrics.exists() else folder
    doc = schema.read(schema.folder_document(folder), where)
    cells = [Cell(dict(c.keys), c.label, c.metrics, None, c.record) for c in doc.cells]
    regions = [
        RegionMap(
            r["title"],
            np.array([[np.nan if c is None else float(c) for c in row] for row in r["C"]]),
            r["row_name"],
            r["col_name"],
            list(r["row_ticks"]),
            r.get("note", ""),
        )
        for r in doc.regions
    ]
    # the study's text beside its metrics (the document names it where not table.md)
    notes = folder / str(doc.fields.get("notes_file", "table.md"))
    # {slug: digest} of the records the run wrote (studies since issue #30)
    expected = None if doc.records is None else dict(doc.records)
    records = {cell_slug(json.loads(k)): rec for k, rec in read_records(folder).items()}
    for c in cells:
        c.records = records.get(c.slug)
        if c.records is not None:
            want = None if expected is None else expected.get(c.slug, NOT_LISTED)
            if want is None:
                log.warning(
                    "%s: the study's results hold no digest for it (written before cpjax "
                    "recorded them); checked against the cell's metrics only",
                    c.records["path"],
                )
            check_record(c.records, c.metrics.to_json(), want, str(where))
    config = folder / "config.toml"
    return Study(
        kind=doc.study,
        title=doc.title,
        folder=folder,
        cells=cells,
        regions=regions,
        figures=_figures(folder),
        config_text=_read_text(config) if config.exists() else None,
        provenance=dict(doc.fields.get("provenance") or {}),
        notes_md=_read_text(notes) if notes.exists() else None,
        summary=list(doc.summary),
        paper=dict(doc.fields.get("paper") or {}),
    )


def last_commit(folder: Path) -> str | None:
    """The last git commit that changed ``folder`` ("hash date subject"), or None
    outside a git checkout (looked up when the report is written)."""
    try:
        out = subprocess.run(
            ["git", "log", "-1", "--format=%H %cs %s", "--", "."],
            cwd=folder,
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    return out.stdout.strip() or None
