"""A study's results folder read into one shape the report draws from: its cells (label,
metrics, per-episode records where the study saved them), region tables, figures,
config and provenance.

The folders it reads, as the studies write them:

* scenario 1 (``metrics.json`` with ``"scenario": "scenario1"``): one cell per controller
  key of ``metrics`` (open, closed, and the paper's ε = 0 runs); the table ``C``;
* scenario 2 (``"scenario": "scenario2"``): one closed-loop cell; the Theorem-1 table and
  the mission's min-over-t regions;
* the shift study (``"study": "shift"``): one cell per (level, controller);
* the adaptive study (``"study": "adaptive"``): one cell per (condition, planner);
* a δ × H sweep (``*_delta_H.jsonl`` with ``*_delta_H_provenance.json``): one cell per row,
  the regions C_{κ|0} of every δ.
"""

from __future__ import annotations

import dataclasses
import logging
import subprocess
from pathlib import Path
from typing import Any

import numpy as np

from cpjax.io import read_json, read_jsonl
from cpjax.report.record import NOT_LISTED, cell_slug, check_record, label_json, read_records

log = logging.getLogger(__name__)

CONTROLLERS = {
    "open": "open loop",
    "closed": "closed loop",
    "open_eps0": "open loop, ε = 0 (paper's cost)",
    "closed_eps0": "closed loop, ε = 0 (paper's cost)",
    "open_samples": "ablation: open loop, sample-time planner (the paper's)",
    "closed_samples": "ablation: closed loop, sample-time planner (the paper's)",
    "closed_planner_eps0": "ablation: closed loop, planner ε = 0",
    "closed_no_regions": "ablation: closed loop, no regions (C = 0)",
}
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
}


@dataclasses.dataclass
class Cell:
    """One cell of a study: label (its coordinates), name (display), metrics (the dict
    of :func:`cpjax.episodes.metrics.summarize`), records (per-episode arrays of
    :func:`cpjax.report.record.record_cell`, or None where the study saved none)."""

    label: dict[str, Any]
    name: str
    metrics: dict[str, Any]
    records: dict[str, Any] | None = None

    @property
    def slug(self) -> str:
        return cell_slug(self.label)

    @property
    def delta(self) -> float:
        return float(self.metrics["verdict"]["delta"])

    @property
    def verdict(self) -> str:
        return self.metrics["verdict"]["value"]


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


def _read_json(path: Path) -> Any:
    return read_json(path, "a study's results file")


def _table(d: dict[str, Any]) -> np.ndarray:
    return np.array([[np.nan if c is None else float(c) for c in row] for row in d["C"]])


def _table_map(t: dict[str, Any], title: str) -> RegionMap:
    """The heat map of a study's region table C[t, κ] (its ``table`` dict)."""
    C = _table(t)
    return RegionMap(
        title, C, "t (mission step)", "κ (steps ahead)", [str(i) for i in range(C.shape[0])]
    )


def _controller(key: str) -> str:
    return CONTROLLERS.get(key, key.replace("_", " "))


def _scenario(doc: dict[str, Any]) -> tuple[list[Cell], list[RegionMap], list[str]]:
    t = doc["table"]
    regions = [
        _table_map(
            t,
            f"C_{{t+κ|t}} (δ = {t['delta']:g}, δ̄ = {t['delta_bar']:.4g}, K = {t['K']}, "
            f"{t['method']})",
        )
    ]
    if doc["scenario"] == "scenario2":
        cells = [Cell({"controller": "closed"}, "closed loop", doc["metrics"])]
        kappa = np.array([[np.nan if c is None else float(c) for c in doc["kappa_regions"]]])
        regions.append(
            RegionMap(
                "mission regions min_t C[t, κ] (used at every step)",
                kappa,
                "",
                "κ (steps ahead)",
                ["min over t"],
                "The paper's scenario-2 choice; no theorem gives these a joint level.",
            )
        )
    else:
        cells = [Cell({"controller": k}, _controller(k), m) for k, m in doc["metrics"].items()]
    return cells, regions, [f"predictor: {doc.get('predictor', {}).get('name', '?')}"]


def _shift(doc: dict[str, Any]) -> tuple[list[Cell], list[RegionMap], list[str]]:
    t = doc["table"]
    cells = [
        Cell(
            {"level": c["level"], "controller": c["controller"]},
            f"{c['level']} · {_controller(c['controller'])}",
            c["metrics"],
        )
        for c in doc["cells"]
    ]
    regions = [
        _table_map(
            t, f"C_{{t+κ|t}} calibrated on the unshifted data (δ = {t['delta']:g}, K = {t['K']})"
        )
    ]
    summary = [
        f"predictor: {doc['predictor']['name']}",
        "levels: " + ", ".join(lv["name"] for lv in doc["levels"]),
    ]
    return cells, regions, summary


def _crowds(doc: dict[str, Any]) -> tuple[list[Cell], list[RegionMap], list[str]]:
    cells = [
        Cell(
            {"part": c["part"], "scene": c["scene"], "policy": c["policy"]},
            f"{c['part']} · {c['scene']} · {c['policy']}",
            c["summary"],
        )
        for c in doc["cells"]
    ]
    regions = [
        _table_map(
            t,
            f"{scene}: Bonferroni C_{{t+κ|t}} calibrated on the other scenes (δ = "
            f"{t['delta']:g}, K = {t['K']})",
        )
        for scene, t in doc["table_dicts"].items()
    ]
    summary = [
        f"predictor: {doc['predictor']['name']}",
        "scenes: " + ", ".join(doc["table_dicts"]),
    ]
    return cells, regions, summary


def _adaptive(doc: dict[str, Any]) -> tuple[list[Cell], list[RegionMap], list[str]]:
    labels = doc.get("labels", {})
    t = doc["table"]
    cells = [
        Cell(
            {"condition": c["condition"], "planner": c["planner"]},
            f"{c['condition']} · {labels.get(c['planner'], c['planner'])}",
            c["metrics"],
        )
        for c in doc["cells"]
    ]
    regions = [
        _table_map(
            t,
            f"Bonferroni C_{{t+κ|t}} (δ = {t['delta']:g}, K = {t['K']}): the fixed row's "
            "regions, ACI's start and the constant inflation's mean",
        )
    ]
    summary = [
        f"predictor: {doc['predictor']['name']}",
        "conditions: " + ", ".join(c["name"] for c in doc["conditions"]),
        "planners: " + ", ".join(labels.get(p, p) for p in doc["planners"]),
    ]
    return cells, regions, summary


def _sweep(rows: list[dict[str, Any]]) -> tuple[list[Cell], list[RegionMap], list[str]]:
    cells = [
        Cell(
            {"mode": r["mode"], "delta": r["delta"], "H": r["H"]},
            f"{r['mode']} loop, δ = {r['delta']:g}, H = {r['H']}",
            r["metrics"],
        )
        for r in rows
    ]
    # C_{κ|0} depends on δ alone (every H reads the first H of the same radii): the row of
    # the largest H per δ
    by_delta: dict[float, list] = {}
    for r in sorted(rows, key=lambda r: r["H"]):
        by_delta[r["delta"]] = r["C_t0"]
    deltas = sorted(by_delta)
    width = max(len(v) for v in by_delta.values())
    C = np.full((len(deltas), width), np.nan)
    for i, d in enumerate(deltas):
        row = [np.nan if c is None else float(c) for c in by_delta[d]]
        C[i, : len(row)] = row
    regions = [
        RegionMap(
            "C_{κ|0} per δ (the regions at t = 0)",
            C,
            "δ",
            "κ (steps ahead)",
            [f"{d:g}" for d in deltas],
        )
    ]
    summary = [
        f"predictor: {rows[0].get('predictor', '?')}",
        "δ: " + ", ".join(f"{d:g}" for d in deltas),
        "H: " + ", ".join(str(h) for h in sorted({r["H"] for r in rows})),
    ]
    return cells, regions, summary


def _slug_of_row(r: dict[str, Any]) -> str:
    return cell_slug({"mode": r["mode"], "delta": r["delta"], "H": r["H"]})


def _figures(folder: Path) -> list[tuple[Path, str]]:
    """The folder's PNGs and GIFs: the known figures first, in FIGURES' order."""
    known = list(FIGURES)
    found = sorted(
        (p for p in folder.iterdir() if p.suffix in (".png", ".gif")),
        key=lambda p: (known.index(p.name) if p.name in known else len(known), p.name),
    )
    return [(p, FIGURES.get(p.name, p.stem.replace("_", " "))) for p in found]


def load(results_dir: str | Path) -> Study:
    """Read a results folder (module docstring); raises ValueError naming the folder when
    it holds none of the studies' outputs."""
    folder = Path(results_dir)
    if not folder.is_dir():
        raise FileNotFoundError(f"results folder {folder} does not exist.")
    sweeps = sorted(folder.glob("*_delta_H.jsonl"))
    metrics = folder / "metrics.json"
    if sweeps:
        jsonl = sweeps[0]
        rows = read_jsonl(jsonl, repair=False)
        if not rows:
            raise ValueError(f"{jsonl} holds no sweep cells yet.")
        cells, regions, summary = _sweep(rows)
        prov_path = jsonl.with_name(jsonl.stem + "_provenance.json")
        prov = _read_json(prov_path) if prov_path.exists() else {}
        prov = prov.get("provenance", prov)  # the sweep's metrics file, or (older) its provenance
        kind, title = "sweep", "δ × H sweep"
        paper: dict[str, Any] = {}
        notes = jsonl.with_suffix(".md")
        # each row holds the digest of its cell's record (sweeps since issue #30)
        expected = {_slug_of_row(r): (r.get("record") or {}).get("digest") for r in rows}
        digests_in = f"its row in {jsonl}"
    elif metrics.exists():
        doc = _read_json(metrics)
        paper = doc.get("paper") or {}
        if doc.get("study") == "shift":
            cells, regions, summary = _shift(doc)
            kind, title = "shift", "Shift study"
        elif doc.get("study") == "crowds":
            cells, regions, summary = _crowds(doc)
            kind, title = "crowds", "A robot among real crowds"
        elif doc.get("study") == "adaptive":
            cells, regions, summary = _adaptive(doc)
            kind, title = "adaptive", "Adaptive study"
        elif doc.get("scenario") in ("scenario1", "scenario2"):
            cells, regions, summary = _scenario(doc)
            kind = doc["scenario"]
            title = {"scenario1": "Scenario 1", "scenario2": "Scenario 2"}[kind]
        else:
            raise ValueError(
                f"{metrics}: not a study's metrics (no 'scenario' or 'study' key); "
                "cpjax report reads the folders of cpjax reproduce, cpjax sweep, the shift "
                "and adaptive studies."
            )
        prov = doc.get("provenance", {})
        notes = folder / "table.md"
        # the digests of the records the run wrote (studies since issue #30)
        expected = doc.get("records")
        digests_in = str(metrics)
    else:
        raise ValueError(
            f"{folder} holds no study results (no metrics.json, no *_delta_H.jsonl); "
            "cpjax report reads the folders of cpjax reproduce, cpjax sweep, the shift and "
            "adaptive studies."
        )
    records = read_records(folder)
    for c in cells:
        c.records = records.get(label_json(c.label))
        if c.records is not None:
            want = None if expected is None else expected.get(c.slug, NOT_LISTED)
            if want is None:
                log.warning(
                    "%s: the study's results hold no digest for it (written before cpjax "
                    "recorded them); checked against the cell's metrics only",
                    c.records["path"],
                )
            check_record(c.records, c.metrics, want, digests_in)
    config = folder / "config.toml"
    return Study(
        kind=kind,
        title=title,
        folder=folder,
        cells=cells,
        regions=regions,
        figures=_figures(folder),
        config_text=_read_text(config) if config.exists() else None,
        provenance=prov,
        notes_md=_read_text(notes) if notes.exists() else None,
        summary=summary,
        paper=paper,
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
