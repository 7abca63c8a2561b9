"""The one schema of a study's ``metrics.json`` (``cpjax.metrics/1``), its reader, and the
migration of the per-study formats that came before it.

A document::

    {
      "schema": "cpjax.metrics/1",
      "study": "scenario1" | "scenario2" | "planners" | "shift" | "adaptive" | "crowds"
               | "sweep" | ...,
      "title": "Scenario 1",
      "cells": [
        {"keys": {"controller": "open", "planner": "sqp", "policy": "bonferroni", ...},
         "label": "open loop",
         "metrics": Metrics.to_json(),
         "record": "controller-open_b33d18",     # its per-episode record, if any
         ...the study's own per-cell fields (ids, run digests, peers' metrics)},
        ...
      ],
      "regions": [{"title", "C", "row_name", "col_name", "row_ticks", "note"}, ...],
      "summary": ["predictor: lstm", ...],
      "notes_file": "table.md",                  # its text beside it (default table.md)
      ...the study's own fields (its table, predictor, paired tests), records, timings_s,
      provenance
    }

A cell's ``keys`` name its coordinates, the *planner* (what computes the inputs: sqp,
ipopt, sampling, cbf) and the *region policy* (what gives the radii: bonferroni,
joint_lp, aci, constant, ...) under those two names, never one for the other; ``label``
is how the tables and the report show the cell. The report
(:mod:`cpjax.report.study`) reads this document alone.

:func:`read` checks a document and reads it into :class:`Document`; a document of an
unknown schema is refused by name. :func:`upgrade` converts the formats each study
wrote before this schema (and a δ × H sweep's JSON lines, :func:`sweep_document`) into
it; :func:`upgrade_folder` rewrites a results folder's ``metrics.json`` with it
(``cpjax upgrade-results DIR``), the numbers unchanged.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cpjax.io import read_json, read_jsonl
from cpjax.provenance import write_json

if TYPE_CHECKING:
    from cpjax.episodes.metrics import Metrics

SCHEMA = "cpjax.metrics/1"
#: the file every study writes its document to
METRICS_FILE = "metrics.json"

#: the controllers of scenario 1, 2 and the shift study, by the key their cells use
CONTROLLER_LABELS = {
    "open": "open loop",
    "closed": "closed loop",
    "open_eps0": "open loop, ε = 0 (paper's cost)",
    "closed_eps0": "closed loop, ε = 0 (paper's cost)",
    "open_samples": "ablation: open loop, sample-time planner (the paper's)",
    "closed_samples": "ablation: closed loop, sample-time planner (the paper's)",
    "closed_planner_eps0": "ablation: closed loop, planner ε = 0",
    "closed_no_regions": "ablation: closed loop, no regions (C = 0)",
}
#: the adaptive study's region policies
POLICY_LABELS = {
    "bonferroni": "fixed, Bonferroni (paper)",
    "joint_lp": "fixed, joint (LP)",
    "aci": "ACI (ACP-MPC)",
    "constant": "constant inflation",
    "bonferroni_samples": "ablation: fixed, Bonferroni, sample-time planner",
}
#: the prefix of the shift study's cells that run another planner ("closed_by_ipopt")
PLANNER_CELL = "closed_by_"
TITLES = {
    "scenario1": "Scenario 1",
    "scenario2": "Scenario 2",
    "planners": "Planners on scenario 1",
    "shift": "Shift study",
    "adaptive": "Adaptive study",
    "crowds": "A robot among real crowds",
    "sweep": "δ × H sweep",
}


def controller_label(key: str) -> str:
    """How the tables show a controller's key (a shift cell's other planner included)."""
    if key.startswith(PLANNER_CELL):
        return f"closed loop, planner {key[len(PLANNER_CELL) :]}"
    return CONTROLLER_LABELS.get(key, key.replace("_", " "))


# ------------------------------------------------------------------------------ types


def _metrics(d: Any) -> Metrics:
    """A cell's metrics read exactly (imported here: the metrics pull in JAX, the
    schema's names do not)."""
    from cpjax.episodes.metrics import Metrics

    return Metrics.from_json(d)


@dataclasses.dataclass(frozen=True)
class Cell:
    """One cell of a study: its keys (coordinates, planner, region policy), the label the
    tables show, its :class:`~cpjax.episodes.metrics.Metrics`, the slug of its
    per-episode record (None: none was saved) and the study's other per-cell fields."""

    keys: Mapping[str, Any]
    label: str
    metrics: Metrics
    record: str | None = None
    extra: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "keys": dict(self.keys),
            "label": self.label,
            "metrics": self.metrics.to_json(),
        }
        if self.record is not None:
            out["record"] = self.record
        return out | dict(self.extra)

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Cell:
        try:
            keys, label, metrics = d["keys"], d["label"], d["metrics"]
        except (KeyError, TypeError) as e:
            raise ValueError(f"a cell needs keys, label and metrics (missing {e}).") from None
        if not isinstance(keys, Mapping) or not isinstance(label, str):
            raise ValueError("a cell's keys must be an object and its label a string.")
        record = d.get("record")
        if record is not None and not isinstance(record, str):
            raise ValueError("a cell's record must be the slug of its record file.")
        extra = {k: v for k, v in d.items() if k not in ("keys", "label", "metrics", "record")}
        return cls(dict(keys), label, _metrics(metrics), record, extra)


@dataclasses.dataclass(frozen=True)
class Document:
    """A study's metrics document as read (:func:`read`): the study's name and title,
    its cells, region maps (dicts of :func:`region_map`), summary lines, the records'
    digests ({slug: digest}, None where the results predate them) and every other field
    (``fields``: the study's table, predictor, paired tests, provenance, ...)."""

    study: str
    title: str
    cells: tuple[Cell, ...]
    regions: tuple[Mapping[str, Any], ...]
    summary: tuple[str, ...]
    records: Mapping[str, str] | None
    fields: Mapping[str, Any]

    def cell(self, **keys: Any) -> Cell:
        """The one cell whose keys hold ``keys`` (``doc.cell(mode="closed")``); raises
        ``KeyError`` naming them when none or several do."""
        found = [c for c in self.cells if all(c.keys.get(k) == v for k, v in keys.items())]
        if len(found) != 1:
            raise KeyError(f"{len(found)} cells of {self.study} have the keys {keys}.")
        return found[0]

    def to_json(self) -> dict[str, Any]:
        return document(
            self.study,
            self.cells,
            regions=self.regions,
            summary=self.summary,
            title=self.title,
            **({} if self.records is None else {"records": dict(self.records)}),
            **self.fields,
        )


def region_map(
    title: str,
    C: Sequence[Sequence[float | None]],
    row_name: str = "t (mission step)",
    col_name: str = "κ (steps ahead)",
    row_ticks: Sequence[str] | None = None,
    note: str = "",
) -> dict[str, Any]:
    """A table of radii the report draws as a heat map (C: rows of radii, None where
    undefined; the rows' ticks default to their indices)."""
    rows = [[None if c is None else float(c) for c in row] for row in C]
    ticks = [str(i) for i in range(len(rows))] if row_ticks is None else list(row_ticks)
    return {
        "title": title,
        "C": rows,
        "row_name": row_name,
        "col_name": col_name,
        "row_ticks": ticks,
        "note": note,
    }


def table_caption(table: Any) -> str:
    """A region table's map caption: C_{t+κ|t} with its δ, δ̄, K and method (``table`` a
    :class:`~cpjax.conformal.RegionTable`)."""
    t = table
    return f"C_{{t+κ|t}} (δ = {t.delta:g}, δ̄ = {t.delta_bar:.4g}, K = {t.K}, {t.method})"


def table_region_map(table: Mapping[str, Any], title: str) -> dict[str, Any]:
    """The heat map of a region table's dict (:meth:`RegionTable.to_dict`), C[t, κ]."""
    return region_map(title, table["C"])


def document(
    study: str,
    cells: Sequence[Cell | Mapping[str, Any]],
    *,
    regions: Sequence[Mapping[str, Any]] = (),
    summary: Sequence[str] = (),
    title: str | None = None,
    **fields: Any,
) -> dict[str, Any]:
    """A study's metrics document (module docstring): the schema's fields first, then
    the study's own (``fields``: any JSON values)."""
    reserved = {"schema", "study", "title", "cells", "regions", "summary"} & set(fields)
    if reserved:
        raise ValueError(f"document: {sorted(reserved)} are the schema's own fields.")
    return {
        "schema": SCHEMA,
        "study": study,
        "title": TITLES.get(study, study) if title is None else title,
        "cells": [c.to_json() if isinstance(c, Cell) else dict(c) for c in cells],
        "regions": [dict(r) for r in regions],
        "summary": list(summary),
        **fields,
    }


# ------------------------------------------------------------------------------ reading


def read(doc: Any, where: str | Path = "a metrics document", *, old: bool = True) -> Document:
    """The document ``doc`` (a ``metrics.json``'s JSON) as :class:`Document`. A document
    of a study's format before this schema is upgraded first (:func:`upgrade`; with
    ``old`` False it is refused, as a study's own output must be in the schema); one of
    another schema, or none a study wrote, raises ``ValueError`` naming ``where``."""
    if not isinstance(doc, Mapping):
        raise ValueError(f"{where}: not a study's metrics (a JSON object was expected).")
    if "schema" not in doc:
        if not old:
            raise ValueError(f"{where}: a metrics document without its schema ({SCHEMA!r}).")
        doc = upgrade(doc, where)
    elif doc["schema"] != SCHEMA:
        raise ValueError(
            f"{where}: metrics schema {doc['schema']!r} is not one this cpjax reads "
            f"({SCHEMA!r}); read it with the cpjax that wrote it, or rerun the study."
        )
    try:
        cells = tuple(Cell.from_json(c) for c in doc["cells"])
        regions = tuple(dict(r) for r in doc.get("regions", ()))
        for r in regions:
            missing = {"title", "C", "row_name", "col_name", "row_ticks"} - set(r)
            if missing:
                raise ValueError(f"a region map lacks {sorted(missing)}")
        out = Document(
            study=str(doc["study"]),
            title=str(doc.get("title") or TITLES.get(doc["study"], doc["study"])),
            cells=cells,
            regions=regions,
            summary=tuple(str(s) for s in doc.get("summary", ())),
            records=doc.get("records"),
            fields={
                k: v
                for k, v in doc.items()
                if k not in ("schema", "study", "title", "cells", "regions", "summary", "records")
            },
        )
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{where}: not a valid {SCHEMA} document ({e}).") from None
    return out


def read_file(path: str | Path) -> Document:
    """:func:`read` of a metrics file."""
    return read(read_json(path, "a study's metrics file"), path)


# ------------------------------------------------------------------------------ upgrade


def _predictor_line(doc: Mapping[str, Any]) -> str:
    p = doc.get("predictor")
    name = p.get("name", "?") if isinstance(p, Mapping) else (p or "?")
    return f"predictor: {name}"


def _planner_of(doc: Mapping[str, Any]) -> str:
    """The planner a study's config names (its provenance), "sqp" where it names none."""
    cfg = (doc.get("provenance") or {}).get("config") or {}
    for part in (cfg, cfg.get("base") or {}, cfg.get("scenario") or {}):
        planner = part.get("planner") if isinstance(part, Mapping) else None
        if isinstance(planner, Mapping) and "name" in planner:
            return str(planner["name"])
    return "sqp"


def _slug(label: Mapping[str, Any]) -> str:
    from cpjax.report.record import cell_slug

    return cell_slug(label)


def _scenario_table_map(t: Mapping[str, Any]) -> dict[str, Any]:
    return table_region_map(
        t,
        f"C_{{t+κ|t}} (δ = {t['delta']:g}, δ̄ = {t['delta_bar']:.4g}, K = {t['K']}, {t['method']})",
    )


def _rest(doc: Mapping[str, Any], *drop: str) -> dict[str, Any]:
    return {k: v for k, v in doc.items() if k not in drop}


def _up_scenario(doc: Mapping[str, Any]) -> dict[str, Any]:
    t, planner = doc["table"], _planner_of(doc)
    policy = t.get("method", "bonferroni")
    if doc["scenario"] == "scenario2":
        cells = [
            Cell(
                {"controller": "closed", "planner": planner, "policy": policy},
                controller_label("closed"),
                _metrics(doc["metrics"]),
                _slug({"controller": "closed"}),
            )
        ]
        kappa = [[None if c is None else float(c) for c in doc["kappa_regions"]]]
        regions = [
            _scenario_table_map(t),
            region_map(
                "mission regions min_t C[t, κ] (used at every step)",
                kappa,
                "",
                "κ (steps ahead)",
                ["min over t"],
                "The paper's scenario-2 choice; no theorem gives these a joint level.",
            ),
        ]
        return document(
            "scenario2",
            cells,
            regions=regions,
            summary=[_predictor_line(doc)],
            **_rest(doc, "scenario", "metrics"),
        )
    cells = [
        Cell(
            {"controller": k, "planner": planner, "policy": policy},
            controller_label(k),
            _metrics(m),
            _slug({"controller": k}),
        )
        for k, m in doc["metrics"].items()
    ]
    return document(
        "scenario1",
        cells,
        regions=[_scenario_table_map(t)],
        summary=[_predictor_line(doc)],
        **_rest(doc, "scenario", "metrics"),
    )


def _up_planners(doc: Mapping[str, Any]) -> dict[str, Any]:
    t = doc["table"]
    cells = []
    for key, m in doc["metrics"].items():
        name, mode = key.split("/")
        cells.append(
            Cell(
                {"planner": name, "mode": mode, "policy": t.get("method", "bonferroni")},
                f"{name}, {mode} loop",
                _metrics(m),
                _slug({"planner": name, "mode": mode}),
            )
        )
    return document(
        "planners",
        cells,
        regions=[_scenario_table_map(t)],
        summary=[
            _predictor_line(doc),
            "planners: " + ", ".join(dict.fromkeys(c.keys["planner"] for c in cells)),
        ],
        **_rest(doc, "scenario", "study", "metrics"),
    )


def _up_shift(doc: Mapping[str, Any]) -> dict[str, Any]:
    t, base = doc["table"], _planner_of(doc)
    cells = []
    for c in doc["cells"]:
        ctrl = c["controller"]
        planner = ctrl[len(PLANNER_CELL) :] if ctrl.startswith(PLANNER_CELL) else base
        policy = "none" if ctrl == "closed_no_regions" else t.get("method", "bonferroni")
        label = {"level": c["level"], "controller": ctrl}
        cells.append(
            Cell(
                {**label, "planner": planner, "policy": policy},
                f"{c['level']} · {controller_label(ctrl)}",
                _metrics(c["metrics"]),
                _slug(label),
                {k: v for k, v in c.items() if k not in ("level", "controller", "metrics")},
            )
        )
    return document(
        "shift",
        cells,
        regions=[
            table_region_map(
                t,
                f"C_{{t+κ|t}} calibrated on the unshifted data (δ = {t['delta']:g}, K = {t['K']})",
            )
        ],
        summary=[
            _predictor_line(doc),
            "levels: " + ", ".join(lv["name"] for lv in doc["levels"]),
        ],
        **_rest(doc, "study", "cells"),
    )


def _up_adaptive(doc: Mapping[str, Any]) -> dict[str, Any]:
    # before this schema the adaptive study called its region policies "planners"
    labels = {**POLICY_LABELS, **(doc.get("labels") or {})}
    t, planner = doc["table"], _planner_of(doc)
    cells = []
    for c in doc["cells"]:
        p = c["planner"]
        cells.append(
            Cell(
                {"condition": c["condition"], "policy": p, "planner": planner},
                f"{c['condition']} · {labels.get(p, p)}",
                _metrics(c["metrics"]),
                _slug({"condition": c["condition"], "planner": p}),
                {
                    **{k: v for k, v in c.items() if k not in ("condition", "planner", "policy")},
                    "policy_spec": c.get("policy"),
                },
            )
        )
    renamed = {"planner": "policy", "only_planner": "only_policy"}
    paired = [
        {renamed.get(k, k): v for k, v in row.items()}
        for row in doc.get("paired_violations_vs_bonferroni", [])
    ]
    rest = _rest(doc, "study", "cells", "planners", "labels", "paired_violations_vs_bonferroni")
    return document(
        "adaptive",
        cells,
        regions=[
            table_region_map(
                t,
                f"Bonferroni C_{{t+κ|t}} (δ = {t['delta']:g}, K = {t['K']}): the fixed row's "
                "regions, ACI's start and the constant inflation's mean",
            )
        ],
        summary=[
            _predictor_line(doc),
            "conditions: " + ", ".join(c["name"] for c in doc["conditions"]),
            "region policies: " + ", ".join(labels.get(p, p) for p in doc["planners"]),
            f"planner: {planner}",
        ],
        region_policies=list(doc["planners"]),
        labels={p: labels.get(p, p) for p in doc["planners"]},
        paired_violations_vs_bonferroni=paired,
        **rest,
    )


def _up_crowds(doc: Mapping[str, Any]) -> dict[str, Any]:
    planner = _planner_of(doc)
    cells = []
    for c in doc["cells"]:
        label = {"part": c["part"], "scene": c["scene"], "policy": c["policy"]}
        cells.append(
            Cell(
                {**label, "planner": planner},
                f"{c['part']} · {c['scene']} · {c['policy']}",
                _metrics(c["summary"]),
                _slug(label),
                {k: v for k, v in c.items() if k not in ("part", "scene", "policy", "summary")},
            )
        )
    tables = doc["table_dicts"]
    return document(
        "crowds",
        cells,
        regions=[
            table_region_map(
                t,
                f"{scene}: Bonferroni C_{{t+κ|t}} calibrated on the other scenes (δ = "
                f"{t['delta']:g}, K = {t['K']})",
            )
            for scene, t in tables.items()
        ],
        summary=[_predictor_line(doc), "scenes: " + ", ".join(tables)],
        **_rest(doc, "study", "cells"),
    )


def sweep_cell(row: Mapping[str, Any], planner: str = "sqp") -> Cell:
    """A δ × H sweep's JSON line (:func:`cpjax.episodes.sweep.run_cells`) as a cell
    (``planner``: the sweep's, its config's ``[planner]``)."""
    label = {"mode": row["mode"], "delta": row["delta"], "H": row["H"]}
    keys = {**label, "planner": planner, "policy": "bonferroni"}
    drop = ("mode", "delta", "H", "metrics", "record", "planner")
    extra = {k: v for k, v in row.items() if k not in drop}
    if row.get("planner") == "samples":  # the ablation's rows: the SQP kept at samples
        extra["planner_safety"] = "samples"
    if row.get("record"):
        extra["record_file"] = row["record"]["file"]
    return Cell(
        keys,
        f"{row['mode']} loop, δ = {row['delta']:g}, H = {row['H']}",
        _metrics(row["metrics"]),
        _slug(label),  # the sweep's records are labelled by (mode, δ, H)
        extra,
    )


def sweep_document(
    rows: Sequence[Mapping[str, Any]],
    fields: Mapping[str, Any] | None = None,
    ablation: Sequence[Mapping[str, Any]] = (),
    planner: str | None = None,
) -> dict[str, Any]:
    """The document of a δ × H sweep from its JSON lines (``rows``; ``ablation``: the
    sample-time planner's, kept as ``ablation_cells``), with ``fields`` (the sweep's
    own: predictor, counts, timings, provenance); ``planner``: the sweep's (None: the
    one its provenance names, "sqp" where it names none)."""
    if not rows:
        raise ValueError("a sweep with no cells has no document.")
    # C_{κ|0} depends on δ alone (every H reads the first H of the same radii): the row
    # of the largest H per δ
    by_delta: dict[float, list] = {}
    for r in sorted(rows, key=lambda r: r["H"]):
        by_delta[r["delta"]] = r["C_t0"]
    deltas = sorted(by_delta)
    width = max(len(v) for v in by_delta.values())
    C = [list(by_delta[d]) + [None] * (width - len(by_delta[d])) for d in deltas]
    fields = dict(fields or {})
    planner = _planner_of(fields) if planner is None else planner
    records = {
        _slug({"mode": r["mode"], "delta": r["delta"], "H": r["H"]}): r["record"]["digest"]
        for r in rows
        if (r.get("record") or {}).get("digest")
    }
    if "records" not in fields and any("record" in r for r in rows):
        fields["records"] = dict(sorted(records.items()))
    ablation_cells: dict[str, Any] = (
        {"ablation_cells": [sweep_cell(a, planner).to_json() for a in ablation]} if ablation else {}
    )
    return document(
        "sweep",
        [sweep_cell(r, planner) for r in rows],
        regions=[
            region_map(
                "C_{κ|0} per δ (the regions at t = 0)",
                C,
                "δ",
                "κ (steps ahead)",
                [f"{d:g}" for d in deltas],
            )
        ],
        summary=[
            f"predictor: {rows[0].get('predictor', '?')}",
            "δ: " + ", ".join(f"{d:g}" for d in deltas),
            "H: " + ", ".join(str(h) for h in sorted({r["H"] for r in rows})),
        ],
        **ablation_cells,
        **fields,
    )


def upgrade(doc: Mapping[str, Any], where: str | Path = "a metrics document") -> dict[str, Any]:
    """The one migration: a metrics document of a study's format before this schema
    (scenario 1 and 2, the planners, shift, adaptive and crowds studies) as a
    ``cpjax.metrics/1`` document with the same numbers (each cell's metrics read through
    :class:`~cpjax.episodes.metrics.Metrics`, which refuses one that is not exact). A
    document already in the schema comes back unchanged; anything else raises
    ``ValueError`` naming ``where`` and what to do."""
    if not isinstance(doc, Mapping):
        raise ValueError(f"{where}: not a study's metrics (a JSON object was expected).")
    if "schema" in doc:
        if doc["schema"] != SCHEMA:
            raise ValueError(
                f"{where}: metrics schema {doc['schema']!r} is not one this cpjax reads "
                f"({SCHEMA!r}); read it with the cpjax that wrote it, or rerun the study."
            )
        return dict(doc)
    study, scenario = doc.get("study"), doc.get("scenario")
    try:
        if study == "planners":
            return _up_planners(doc)
        if study == "shift":
            return _up_shift(doc)
        if study == "adaptive":
            return _up_adaptive(doc)
        if study == "crowds":
            return _up_crowds(doc)
        if study is None and scenario in ("scenario1", "scenario2"):
            return _up_scenario(doc)
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise ValueError(
            f"{where}: a {study or scenario} metrics file of an older cpjax that this one "
            f"cannot upgrade ({type(e).__name__}: {e}); rerun the study to rewrite it."
        ) from None
    raise ValueError(
        f"{where}: not a study's metrics (no 'schema', and no older study format: "
        f"study {study!r}, scenario {scenario!r}); cpjax reads the metrics.json that "
        "cpjax reproduce, cpjax sweep and the studies write (rerun the study to rewrite it)."
    )


def _sweep_files(folder: Path) -> tuple[Path, Path | None] | None:
    sweeps = sorted(p for p in folder.glob("*_delta_H.jsonl"))
    if not sweeps:
        return None
    prov = sweeps[0].with_name(sweeps[0].stem + "_provenance.json")
    return sweeps[0], prov if prov.exists() else None


def folder_document(folder: str | Path) -> dict[str, Any]:
    """The ``cpjax.metrics/1`` document of a results folder: its ``metrics.json``
    (upgraded where older), or, in a δ × H sweep's folder written before the schema, the
    document of its JSON lines and provenance file. Raises ``ValueError`` naming the
    folder when it holds neither."""
    folder = Path(folder)
    metrics = folder / METRICS_FILE
    if metrics.exists():
        return upgrade(read_json(metrics, "a study's metrics file"), metrics)
    found = _sweep_files(folder)
    if found is None:
        raise ValueError(
            f"{folder} holds no study results (no {METRICS_FILE}, no *_delta_H.jsonl); "
            "cpjax reads the folders of cpjax reproduce, cpjax sweep and the studies."
        )
    jsonl, prov_path = found
    rows = read_jsonl(jsonl, repair=False)
    if not rows:
        raise ValueError(f"{jsonl} holds no sweep cells yet.")
    ab = jsonl.with_name(jsonl.stem + "_samples.jsonl")
    ablation = read_jsonl(ab, repair=False) if ab.exists() else []
    fields: dict[str, Any] = {"notes_file": jsonl.with_suffix(".md").name}
    if prov_path is not None:
        prov = read_json(prov_path, "a sweep's provenance file")
        # the sweep's metrics file, or (older) its provenance alone
        # ("cells": their count, which the document's cells now are)
        fields |= (
            _rest(prov, "study", "records", "cells")
            if "provenance" in prov
            else {"provenance": prov}
        )
        if "records" in prov:
            fields["records"] = prov["records"]
    return sweep_document(rows, fields, ablation)


def upgrade_folder(folder: str | Path) -> Path:
    """Rewrite ``folder``'s metrics in the schema (``metrics.json``; a sweep's folder
    gets one made from its JSON lines); returns the path written. The numbers are the
    old file's (:func:`upgrade`)."""
    folder = Path(folder)
    doc = folder_document(folder)
    read(doc, folder / METRICS_FILE)  # what is written must read back
    path = folder / METRICS_FILE
    write_json(path, doc, indent=None)
    return path


__all__ = [
    "CONTROLLER_LABELS",
    "Cell",
    "Document",
    "METRICS_FILE",
    "POLICY_LABELS",
    "SCHEMA",
    "controller_label",
    "document",
    "folder_document",
    "read",
    "read_file",
    "region_map",
    "sweep_document",
    "table_region_map",
    "upgrade",
    "upgrade_folder",
]
