"""One HTML page per study: :func:`write_report`.

The page needs no network and runs no script: charts are inline SVG (matplotlib) and
the style sheet is inline. The study's figures, snapshots and GIFs are files of its
results folder, and the page links them by a relative path from where it is written
(``src="episodes/closed_e12.png"``), so the page stays small and the folder (page and
files together) is what one keeps or copies; an image outside the folder is embedded.
``embed=True`` (``cpjax report --embed``) embeds every image as a base64 data URI
instead: one self-contained file to send on its own (the committed pages were 14 MB so).
It holds, from the results folder alone (:mod:`cpjax.report.study`):

* the verdict of every cell, coloured, with violations, coverage event, premises, cost,
  closest approach and certification, and the verdict's reasons;
* violation rates with their 95 % intervals against δ, and the coverage event against
  its guarantee;
* coverage per horizon κ against the per-region level;
* the cost distributions (box plots where the study recorded per-episode costs);
* heat maps of the region tables C_{τ|t};
* the worst episodes by margin, each with its snapshot (and GIF) where the study saved
  them with :func:`cpjax.report.record.record_cell`, else the closest approach per cell;
* the study's own figures, its config.toml and provenance (git commit, versions, machine),
  and its table.md.
"""

from __future__ import annotations

import base64
import dataclasses
import datetime
import html
import os
import urllib.parse
from pathlib import Path
from typing import Any

import numpy as np

from cpjax._version import __version__
from cpjax.io import atomic_write_text
from cpjax.plots import charts
from cpjax.report.study import Cell, Study, last_commit, load

REPORT_NAME = "report.html"
WORST_TABLE = 10  # rows of the study-wide table of worst episodes

CSS = """
body{font:14px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,Helvetica,Arial,sans-serif;
margin:0;color:#1f2328;background:#fff}
header{padding:14px 24px 10px;background:#f6f8fa;border-bottom:1px solid #d0d7de}
header h1{margin:0 0 4px;font-size:22px}
nav{position:sticky;top:0;background:#fff;border-bottom:1px solid #d0d7de;padding:6px 24px;
z-index:1;font-size:13px}
nav a{margin-right:14px;color:#0969da;text-decoration:none}
main{padding:4px 24px 40px}
h2{margin:26px 0 8px;padding-top:6px;border-top:1px solid #eaeef2;font-size:18px}
h3{margin:18px 0 6px;font-size:15px}
table{border-collapse:collapse;font-size:12px;margin:6px 0}
th,td{border:1px solid #d0d7de;padding:3px 6px;text-align:left;vertical-align:top}
th{background:#f6f8fa;font-weight:600}
td.l{white-space:nowrap}
td.n{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
ul.why{font-size:12.5px;max-width:1200px;padding-left:20px}
ul.why li{margin:3px 0}
.wide{overflow-x:auto;max-width:100%}
.v{font-weight:700;white-space:nowrap;padding:1px 6px;border-radius:4px;background:#eaeef2;
color:#57606a}
.v-HELD{background:#dafbe1;color:#1a7f37}
.v-CERTIFIED{background:#ddf4ff;color:#0969da}
.v-NOT_ESTABLISHED{background:#fff8c5;color:#9a6700}
.v-VIOLATED{background:#ffebe9;color:#cf222e}
.bad{color:#cf222e;font-weight:700}
.ok{color:#1a7f37}
.note{color:#57606a;font-size:12.5px;max-width:1100px}
figure{margin:8px 0 18px}
figcaption{font-size:12px;color:#57606a;max-width:1000px}
svg{max-width:100%;height:auto}
img{max-width:100%;height:auto;border:1px solid #eaeef2}
.eps{display:flex;flex-wrap:wrap;gap:12px;align-items:flex-start}
.ep{border:1px solid #d0d7de;border-radius:6px;padding:6px;max-width:560px}
pre{background:#f6f8fa;padding:8px;overflow:auto;font-size:12px;max-height:480px}
"""


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _badge(value: str) -> str:
    return f'<span class="v v-{_e(value)}">{_e(value)}</span>'


def _rate(r: Any, digits: int = 3) -> str:
    """ "k/n = rate [lo, hi]" of a rate of the metrics (:class:`~cpjax.episodes.metrics.Rate`)."""
    lo, hi = r.ci95
    rate = "—" if r.rate is None else f"{r.rate:.{digits}f}"
    return f"{r.count}/{r.n} = {rate} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _two_lines(text: str) -> str:
    """A rate "k/n = r [lo, hi]" with its interval on a second line (narrow columns)."""
    head, sep, ci = text.partition(" [")
    return _e(head) + (f"<br>[{_e(ci)}" if sep else "")


def _num(x: float | None, fmt: str = ".1f") -> str:
    return "—" if x is None else format(x, fmt)


def _data_uri(path: Path) -> str:
    mime = {".png": "image/png", ".gif": "image/gif"}[path.suffix]
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


@dataclasses.dataclass(frozen=True)
class Images:
    """How the page refers to an image file: a relative link from the page's folder
    ``page_dir`` to a file inside the results folder ``root``, else (``embed``, or a
    file outside ``root``) a data URI."""

    root: Path
    page_dir: Path
    embed: bool = False

    def src(self, path: Path) -> str:
        """The ``src`` of the image file ``path``."""
        path = Path(path)
        if not self.embed and path.resolve().is_relative_to(self.root.resolve()):
            try:
                rel = os.path.relpath(path.absolute(), self.page_dir.absolute())
            except ValueError:  # another drive (Windows): no relative path
                return _data_uri(path)
            return urllib.parse.quote(Path(rel).as_posix())
        return _data_uri(path)

    def img(self, path: Path, alt: str) -> str:
        return f'<img src="{_e(self.src(path))}" alt="{_e(alt)}" loading="eager">'


# ------------------------------------------------------------------------------- sections


def _verdict_table(study: Study) -> str:
    # the cell's label, as the study wrote it in its metrics (it names the cell's keys)
    keys = set().union(*(c.label for c in study.cells))
    # a δ column where the cells' δ differ and their keys do not say it
    with_delta = "delta" not in keys and len({c.delta for c in study.cells}) > 1
    head = ["cell"] + [
        "verdict",
        "violations (95 % CI)",
        *(["δ"] if with_delta else []),
        "at samples",
        "coverage event (95 % CI)",
        "guaranteed",
        "slack ep.",
        "fallback ep.",
        "goal",
        "cost J (mean)",
        "min margin (m)",
        "closest (m)",
        "certify: need / have",
    ]
    rows = []
    for c in study.cells:
        m = c.metrics
        ev = m.coverage_event
        g = ev.guaranteed
        ev_bad = g is not None and ev.ci95[1] < g
        v_bad = m.eps > 0 and m.violations.ci95[0] > c.delta
        viol = _rate(m.violations) if m.eps > 0 else "not measurable at ε = 0"
        mm = m.min_margin.continuous
        cert = m.certification
        certified = "✓" if cert["certified_rate_le_delta"] else "✗"
        name = _e(c.name)
        if c.records is not None:
            name = f'<a href="#cell-{c.slug}" title="worst episodes">{name}</a>'
        labels = [f'<td class="l">{name}</td>']
        rows.append(
            "<tr>"
            + "".join(labels)
            + f"<td>{_badge(c.verdict)}</td>"
            + f'<td class="n{" bad" if v_bad else ""}">{_two_lines(viol)}</td>'
            + (f'<td class="n">{c.delta:g}</td>' if with_delta else "")
            + f'<td class="n">{m.violations_at_samples.count}</td>'
            + f'<td class="n{" bad" if ev_bad else ""}">{_two_lines(_rate(ev))}</td>'
            + f'<td class="n">{"none" if g is None else f"{g:.4g}"}</td>'
            + f'<td class="n">{m.episodes_with_slack.count}</td>'
            + f'<td class="n">{m.episodes_with_fallback.count}</td>'
            + f'<td class="n">{m.goal_reached.count}/{m.episodes}</td>'
            + f'<td class="n">{_num(m.cost.all.mean)}</td>'
            + f'<td class="n{" bad" if mm is not None and mm < 0 else ""}">{_num(mm, "+.3f")}</td>'
            + f'<td class="n">{_num(None if mm is None else mm + m.eps, ".3f")}</td>'
            + f'<td class="n">{cert["violation_free_needed"]} / '
            + f"{cert['violation_free_episodes']} {certified}</td>"
            + "</tr>"
        )
    reasons = "".join(
        f"<li>{_e(c.name)}: {_badge(c.verdict)} "
        f"{_e('; '.join(c.metrics.verdict.reasons) or 'every premise held')}.</li>"
        for c in study.cells
    )
    return (
        '<div class="wide"><table id="verdict-table"><thead><tr>'
        + "".join(f"<th>{_e(h)}</th>" for h in head)
        + "</tr></thead><tbody>"
        + "".join(rows)
        + "</tbody></table></div>"
        + _paper(study)
        + f'<h3>Why each verdict</h3><ul class="why">{reasons}</ul>'
    )


def _paper(study: Study) -> str:
    if not study.paper:
        return ""
    rows = [(k.replace("_", " "), v) for k, v in study.paper.items()]
    return "<h3>What the paper reports</h3>" + _kv(rows)


def _figure(svg: str | None, caption: str) -> str:
    if svg is None:
        return f'<p class="note">{_e(caption)}: nothing to draw.</p>'
    return f"<figure>{svg}<figcaption>{_e(caption)}</figcaption></figure>"


def _worst_table(study: Study) -> str:
    picked = []
    for c in study.cells:
        rec = c.records
        if rec is None or c.metrics.eps <= 0:  # at ε = 0 a margin is a distance
            continue
        for e in rec["worst"]:
            picked.append((float(rec["margin"][e]), float(rec["eps"]), c, int(e)))
    picked.sort(key=lambda p: p[0])
    rows = [
        f'<tr><td><a href="#ep-{c.slug}-{e}">{_e(c.name)}</a></td><td class="n">{e}</td>'
        f'<td class="n{" bad" if m < 0 else ""}">{m:+.3f}</td>'
        f'<td class="n">{m + eps:.3f}</td><td>{_badge(c.verdict)}</td></tr>'
        for m, eps, c, e in picked[:WORST_TABLE]
    ]
    return (
        "<table><thead><tr><th>cell</th><th>episode</th><th>min margin (m)</th>"
        "<th>closest (m)</th><th>cell verdict</th></tr></thead><tbody>"
        + "".join(rows)
        + "</tbody></table>"
    )


def _yes(x: bool, bad: bool = True) -> str:
    return f'<span class="{"bad" if bad else "ok"}">yes</span>' if x else "no"


def _records(c: Cell) -> dict[str, Any]:
    """The per-episode records of a cell the report lists (one that has them)."""
    if c.records is None:
        raise ValueError(f"cell {c.name!r} has no per-episode records to list")
    return c.records


def _cell_episodes(c: Cell, dt: float | None, images: Images) -> str:
    rec = _records(c)
    eps = float(rec["eps"])
    figs = {f["episode"]: f for f in rec["figures"]}
    rows, tiles, names = [], [], []
    for e in (int(i) for i in rec["worst"]):
        m = float(rec["margin"][e])
        step = int(rec["closest_step"][e])
        when = "—" if step < 0 else f"[{step}, {step + 1}]"
        if dt and step >= 0:
            when += f" ({step * dt:.2f}–{(step + 1) * dt:.2f} s)"
        names.append(f"episode {e}")
        rows.append(
            f'<tr id="ep-{c.slug}-{e}"><td class="n">{e}</td>'
            f'<td class="n{" bad" if m < 0 else ""}">{m:+.3f}</td>'
            f'<td class="n">{m + eps:.3f}</td><td class="n">{when}</td>'
            f'<td class="n">{float(rec["margin_at_samples"][e]):+.3f}</td>'
            f"<td>{_yes(rec['violated'][e])}</td><td>{_yes(rec['fallback'][e])}</td>"
            f"<td>{_yes(rec['slack'][e])}</td><td>{_yes(rec['in_event'][e], bad=False)}</td>"
            f"<td>{_yes(rec['goal_reached'][e], bad=False)}</td>"
            f'<td class="n">{float(rec["cost"][e]):.1f}</td></tr>'
        )
        f = figs.get(e)
        if f:
            png = images.img(rec["folder"] / f["png"], f"episode {e} at its closest approach")
            tiles.append(
                f'<div class="ep">{png}<div class="note">episode {e} at the start of the '
                "interval of its closest approach</div></div>"
            )
            if f["gif"]:
                gif = images.img(rec["folder"] / f["gif"], f"episode {e}, every step")
                tiles.append(
                    f'<div class="ep">{gif}<div class="note">episode {e}, step by step</div></div>'
                )
    table = (
        "<table><thead><tr><th>episode</th><th>min margin (m)</th><th>closest (m)</th>"
        "<th>closest in interval</th><th>min margin at samples (m)</th><th>violation</th>"
        "<th>fallback</th><th>slack</th><th>inside coverage event</th><th>goal</th>"
        "<th>J</th></tr></thead><tbody>" + "".join(rows) + "</tbody></table>"
    )
    B = len(rec["margin"])
    head = (
        f'<h3 id="cell-{c.slug}">{_e(c.name)} {_badge(c.verdict)}</h3>'
        f'<p class="note">The {len(rec["worst"])} smallest margins of its {B} episodes '
        f"(margin = distance − ε, ε = {eps:g} m; negative: a violation). "
        f"Violations {int(rec['violated'].sum())}/{B}.</p>"
    )
    chart = _figure(
        charts.margin_timeline(rec, names),
        "Margin over the mission of these episodes (the dashed line: c = 0, the safety "
        "distance reached).",
    )
    return head + table + chart + f'<div class="eps">{"".join(tiles)}</div>'


def _worst_section(study: Study, dt: float | None, images: Images) -> str:
    out = []
    recorded = [c for c in study.cells if c.records is not None]
    missing = [c for c in study.cells if c.records is None]
    if recorded:
        out.append(
            '<p class="note">The study-wide worst episodes by their smallest continuous '
            "margin; each links to its row, its margin timeline and its snapshot below.</p>"
        )
        out.append(_worst_table(study))
        # the cells judged at ε > 0 first, each by its smallest margin
        order = sorted(
            recorded,
            key=lambda c: (c.metrics.eps <= 0, float(np.min(_records(c)["margin"]))),
        )
        out += [_cell_episodes(c, dt, images) for c in order]
    if missing:
        rows = sorted(
            missing,
            key=lambda c: (
                c.metrics.min_margin.continuous is None,
                c.metrics.min_margin.continuous or 0.0,
            ),
        )
        out.append(
            '<p class="note">'
            + ("These cells" if recorded else "This run")
            + " saved no per-episode records (<code>episodes/*.npz</code>, written by "
            "<code>cpjax.report.record.record_cell</code>), so their episodes cannot be "
            "drilled into here; their closest approach over all episodes, from "
            "metrics.json:</p>"
        )
        out.append(
            "<table><thead><tr><th>cell</th><th>min margin (m), continuous</th>"
            "<th>at samples</th><th>violations</th><th>verdict</th></tr></thead><tbody>"
            + "".join(
                f"<tr><td>{_e(c.name)}</td>"
                f'<td class="n">{_num(c.metrics.min_margin.continuous, "+.3f")}</td>'
                f'<td class="n">{_num(c.metrics.min_margin.at_samples, "+.3f")}</td>'
                f'<td class="n">{c.metrics.violations.count}/'
                f"{c.metrics.violations.n}</td><td>{_badge(c.verdict)}</td></tr>"
                for c in rows
            )
            + "</tbody></table>"
        )
    return "".join(out)


def _kv(rows: list[tuple[str, Any]]) -> str:
    return (
        "<table>"
        + "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in rows)
        + "</table>"
    )


def _provenance(study: Study) -> str:
    p = study.provenance or {}
    git = p.get("git") or {}
    commit = (
        f"{git.get('commit')}{' (with uncommitted changes)' if git.get('dirty') else ''}"
        if git.get("commit")
        else "not recorded by this run"
    )
    wall = p.get("wall_time_s")
    rows = [
        ("git commit of the run", commit),
        ("last commit that changed this folder (at report time)", last_commit(study.folder) or "—"),
        ("date of the run", p.get("date", "—")),
        ("seed", p.get("seed", "—")),
        ("wall time of the run (s)", "—" if wall is None else f"{wall:.0f}"),
    ]
    out = ["<h3>Run</h3>", _kv(rows)]
    if p.get("versions"):
        out += ["<h3>Versions</h3>", _kv(sorted(p["versions"].items()))]
    if p.get("machine"):
        out += ["<h3>Machine</h3>", _kv(list(p["machine"].items()))]
    if study.config_text:
        out += [
            "<h3>config.toml</h3>",
            '<p class="note">The effective configuration; <code>--config</code> of this '
            "file reruns the study.</p>",
            f"<pre>{_e(study.config_text)}</pre>",
        ]
    return "".join(out)


def _figures(study: Study, images: Images) -> str:
    if not study.figures:
        return '<p class="note">The study saved no figures.</p>'
    return "".join(
        f"<figure>{images.img(p, cap)}<figcaption>{_e(p.name)}: {_e(cap)}</figcaption></figure>"
        for p, cap in study.figures
    )


def _legend() -> str:
    """What each verdict means, with its badge."""
    from cpjax.episodes.safety import VERDICT_MEANING

    items = "".join(
        f"<li>{_badge(v.value)} {_e(text)}.</li>" for v, text in VERDICT_MEANING.items()
    )
    return f'<ul class="why">{items}</ul><p class="note">Verdict rules: docs/safety.md.</p>'


def _dt(study: Study) -> float | None:
    cfg = (study.provenance or {}).get("config") or {}
    for d in (cfg.get("mpc"), (cfg.get("base") or {}).get("mpc")):
        if isinstance(d, dict) and "dt" in d:
            return float(d["dt"])
    return None


def render(study: Study, page: str | Path | None = None, *, embed: bool = False) -> str:
    """The report page of a loaded study, as HTML text, to be written at ``page``
    (default ``study.folder/report.html``: its images are linked relative to it) or,
    with ``embed``, self-contained (every image a data URI)."""
    page = Path(page) if page is not None else Path(study.folder) / REPORT_NAME
    images = Images(Path(study.folder), page.parent, embed)
    dt = _dt(study)
    counts: dict[str, int] = {}
    for c in study.cells:
        counts[c.verdict] = counts.get(c.verdict, 0) + 1
    verdicts = ", ".join(
        f"{counts[v]} {_badge(v)}"
        for v in sorted(counts, key=lambda v: (charts.verdict_order(v), v))
    )
    deltas = sorted({c.delta for c in study.cells})
    if len(deltas) == 1:
        verdicts += f"; δ = {deltas[0]:g}"
    sections = (
        [
            (
                "verdicts",
                "Verdict per cell",
                _verdict_table(study)
                + '<p class="note">Violations count the continuous margin (robot and agents moving '
                "linearly between samples); red where the 95 % lower bound exceeds δ, or the "
                "coverage event's upper bound lies below its guarantee. Min margin: the smallest "
                "distance − ε over all episodes; closest: that distance. Certify: violation-free "
                "episodes needed to certify “rate ≤ δ” at 95 % and this cell's count (✓ when its "
                "one-sided upper bound is ≤ δ).</p>" + _legend(),
            ),
            (
                "violations",
                "Violations against δ",
                _figure(
                    charts.violations(study.cells),
                    "Violation rate per cell with its 95 % "
                    "Clopper–Pearson interval (colour: the cell's verdict), the rate at the "
                    "samples alone, and δ.",
                )
                + _figure(
                    charts.coverage_event(study.cells),
                    "Episodes inside the coverage event "
                    "their controller's theorem rests on (Theorem 2: every C_{τ|0}; Theorem 3: "
                    "every one-step C_{t+1|t}), against the level the theorem guarantees.",
                ),
            ),
            (
                "coverage",
                "Coverage per horizon",
                _figure(
                    charts.coverage_per_horizon(study.cells, dt),
                    "Coverage of each region κ "
                    "steps ahead: C_{κ|0} with its 95 % interval, and the mean over t of "
                    "C_{t+κ|t}, against the level every single region is guaranteed "
                    "(1 − δ/T for a Bonferroni table).",
                ),
            ),
            (
                "cost",
                "Cost",
                _figure(
                    charts.costs(study.cells),
                    "The paper's cost J = Σ v² per cell, over all episodes.",
                ),
            ),
        ]
        if study.cells
        else []
    ) + [
        (
            "regions",
            "Regions C_{τ|t}",
            "".join(
                _figure(charts.heatmap(r), r.title + (f". {r.note}" if r.note else ""))
                for r in study.regions
            ),
        ),
        *(
            [("worst", "Worst episodes by margin", _worst_section(study, dt, images))]
            if study.cells
            else []
        ),
        ("figures", "The study's figures", _figures(study, images)),
        ("provenance", "Config and provenance", _provenance(study)),
    ]
    if study.notes_md:
        sections.append(
            (
                "notes",
                "The study's table (markdown)",
                f"<details><summary>table.md</summary><pre>{_e(study.notes_md)}</pre></details>",
            )
        )
    cells_line = (
        f"{len(study.cells)} cells: {verdicts}. "
        if study.cells
        else "No episode cells: this study plans no robot (its numbers are its region maps, "
        "figures and table). "
    )
    now = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    nav = "".join(f'<a href="#{k}">{_e(title)}</a>' for k, title, _ in sections)
    body = "".join(f'<h2 id="{k}">{_e(title)}</h2>{content}' for k, title, content in sections)
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{_e(study.title)} · cpjax report</title><style>{CSS}</style></head><body>"
        f"<header><h1>{_e(study.title)}</h1>"
        f'<div class="note">{cells_line}'
        + _e("; ".join(study.summary))
        + f". Results folder <code>{_e(study.folder)}</code>; report written {now} by cpjax "
        f"{_e(__version__)}.</div></header><nav>{nav}</nav><main>{body}</main></body></html>\n"
    )


def write_report(
    results_dir: str | Path, out: str | Path | None = None, *, embed: bool = False
) -> Path:
    """Write the report of the study in ``results_dir`` to ``out`` (default
    ``results_dir/report.html``), atomically; returns its path.

    The page links the folder's images by relative paths (keep it beside them: a page
    written elsewhere links back into the folder); ``embed``: every image inside the
    page instead, a single file to share (several MB for a study with many episodes)."""
    study = load(results_dir)
    path = Path(out) if out is not None else Path(results_dir) / REPORT_NAME
    atomic_write_text(path, render(study, path, embed=embed))
    return path
