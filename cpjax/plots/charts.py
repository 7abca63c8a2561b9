"""The report's charts, drawn with matplotlib (Agg) and returned as inline SVG text.

Each chart takes the study's cells (:class:`cpjax.report.study.Cell`) and draws what
their metrics hold; none recomputes a metric, except the Clopper–Pearson interval of a
per-horizon coverage rate, which metrics.json stores as a rate of its episodes
(:func:`cpjax.stats.clopper_pearson`, the intervals every table uses). SVG ids are
prefixed per chart so that many charts can share one page.
"""

from __future__ import annotations

import io
import itertools
import re
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from cpjax.stats import clopper_pearson

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: one colour per verdict, strongest first; older metrics.json files hold the first,
#: third and fourth alone
VERDICT_COLOURS = {
    "HELD": "#1a7f37",
    "CERTIFIED": "#0969da",
    "NOT_ESTABLISHED": "#bf8700",
    "VIOLATED": "#cf222e",
}
UNKNOWN_COLOUR = "#6e7781"  # a verdict this version does not know


def verdict_colour(value: str) -> str:
    """The colour of a verdict (grey for one this version does not know)."""
    return VERDICT_COLOURS.get(value, UNKNOWN_COLOUR)


def verdict_order(value: str) -> int:
    """A verdict's rank, strongest first (unknown ones last)."""
    order = list(VERDICT_COLOURS)
    return order.index(value) if value in order else len(order)


_ids = itertools.count()


def _horizontal() -> dict:
    """Box plots drawn along x (matplotlib ≥ 3.10 names it ``orientation``)."""
    import matplotlib

    major, minor = (int(v) for v in matplotlib.__version__.split(".")[:2])
    return {"orientation": "horizontal"} if (major, minor) >= (3, 10) else {"vert": False}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"svg.fonttype": "none", "svg.hashsalt": "cpjax-report"})
    return plt


def svg(fig: Figure) -> str:
    """The figure as an ``<svg>`` element (no XML prolog), its ids made unique."""
    plt = _plt()
    buf = io.StringIO()
    fig.savefig(buf, format="svg", metadata={"Date": None})
    plt.close(fig)
    text = buf.getvalue()
    text = text[text.index("<svg") :]
    prefix = f"c{next(_ids)}-"
    text = re.sub(r'\bid="([^"]+)"', lambda m: f'id="{prefix}{m.group(1)}"', text)
    text = re.sub(r"url\(#([^)]+)\)", lambda m: f"url(#{prefix}{m.group(1)})", text)
    return re.sub(r'href="#([^"]+)"', lambda m: f'href="#{prefix}{m.group(1)}"', text)


def _forest(n: int, width: float = 9.0):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(width, 0.3 * n + 1.6), layout="constrained")
    ax.set_ylim(n - 0.5, -0.5)
    ax.grid(axis="x", color="0.9")
    return fig, ax


def _verdict_handles(cells) -> list:
    from matplotlib.lines import Line2D

    seen = sorted({c.verdict for c in cells}, key=lambda v: (verdict_order(v), v))
    return [
        Line2D([], [], color=verdict_colour(v), marker="o", ls="none", label=f"verdict {v}")
        for v in seen
    ]


def violations(cells: Sequence[Any]) -> str | None:
    """Violation rate (continuous margin) with its 95 % interval per cell, the rate at
    the samples beside it, and δ; cells at ε = 0 (not measurable) are left out."""
    from matplotlib.lines import Line2D

    shown = [c for c in cells if c.metrics.eps > 0]
    if not shown:
        return None
    fig, ax = _forest(len(shown))
    for y, c in enumerate(shown):
        v, s = c.metrics.violations, c.metrics.violations_at_samples
        lo, hi = v.ci95
        colour = verdict_colour(c.verdict)
        ax.plot([lo, hi], [y, y], color=colour, lw=2)
        ax.plot(v.rate, y, "o", color=colour, ms=6)
        ax.plot(s.rate, y, "D", mfc="white", mec="0.3", ms=4)
        ax.plot(c.delta, y, "|", color="black", ms=14, mew=2)
    ax.set_yticks(range(len(shown)), [c.name for c in shown], fontsize=8)
    ax.set_xlabel("episodes with a violation (rate), 95 % Clopper–Pearson interval")
    ax.set_xlim(left=0)
    handles = _verdict_handles(shown) + [
        Line2D([], [], marker="D", mfc="white", mec="0.3", ls="none", label="rate at samples"),
        Line2D([], [], marker="|", color="black", ms=12, mew=2, ls="none", label="δ (the bound)"),
    ]
    fig.legend(handles=handles, fontsize=7, loc="outside lower center", ncol=len(handles))
    return svg(fig)


def coverage_event(cells: Sequence[Any]) -> str | None:
    """The share of episodes inside the event each controller's theorem rests on, with
    its 95 % interval, against the level the theorem guarantees."""
    from matplotlib.lines import Line2D

    fig, ax = _forest(len(cells))
    for y, c in enumerate(cells):
        ev = c.metrics.coverage_event
        lo, hi = ev.ci95
        colour = verdict_colour(c.verdict)
        ax.plot([lo, hi], [y, y], color=colour, lw=2)
        ax.plot(ev.rate, y, "o", color=colour, ms=6)
        if ev.guaranteed is None:
            ax.annotate(
                "no guarantee",
                (hi, y),
                xytext=(6, 0),
                textcoords="offset points",
                va="center",
                fontsize=7,
                color="0.4",
            )
        else:
            ax.plot(ev.guaranteed, y, "|", color="black", ms=14, mew=2)
    ax.set_yticks(range(len(cells)), [c.name for c in cells], fontsize=8)
    ax.set_xlabel("episodes inside the theorem's coverage event (rate), 95 % interval")
    ax.set_xlim(right=1.0)
    handles = _verdict_handles(cells) + [
        Line2D([], [], marker="|", color="black", ms=12, mew=2, ls="none", label="guaranteed level")
    ]
    fig.legend(handles=handles, fontsize=7, loc="outside lower center", ncol=len(handles))
    return svg(fig)


def _horizon_series(cells):
    """Distinct per-κ coverage series: (names, per-cell level, n, rate f[T, H]), cells
    whose coverage is the same (the same test scores and regions) merged."""
    groups: dict[tuple, list] = {}
    for c in cells:
        cov = c.metrics.coverage
        rate = np.array(
            [[np.nan if r is None else r for r in row] for row in cov.marginal_rate], float
        )
        level = cov.marginal_pooled.guaranteed
        key = (level, c.metrics.episodes, rate.tobytes(), rate.shape)
        groups.setdefault(key, [level, c.metrics.episodes, rate, []])[3].append(c.name)
    return [(names, level, n, rate) for level, n, rate, names in groups.values()]


def coverage_per_horizon(cells: Sequence[Any], dt: float | None = None) -> str | None:
    """Per κ steps ahead: coverage of the region C_{κ|0} (points, 95 % interval) and the
    mean over t of C_{t+κ|t} (line), against the level each region is guaranteed (1 − δ̄
    for a Bonferroni table); one panel per level."""
    plt = _plt()
    series = _horizon_series(cells)
    if not series:
        return None
    levels = sorted({s[1] for s in series}, key=lambda g: (g is None, g or 0))
    fig, axes = plt.subplots(
        1, len(levels), figsize=(4.6 * len(levels) + 1.0, 3.4), layout="constrained", squeeze=False
    )
    for ax, level in zip(axes[0], levels, strict=True):
        mine = [s for s in series if s[1] == level]
        for i, (names, _, n, rate) in enumerate(mine):
            k = np.arange(1, rate.shape[1] + 1)
            r0 = rate[0]
            ok = np.isfinite(r0)
            ci = np.array([clopper_pearson(round(r * n), n) for r in r0[ok]]).reshape(-1, 2)
            colour = f"C{i}"
            label = names[0] + (f" (+{len(names) - 1} with the same coverage)" if names[1:] else "")
            ax.errorbar(
                k[ok],
                r0[ok],
                yerr=[r0[ok] - ci[:, 0], ci[:, 1] - r0[ok]],
                fmt="o",
                ms=3,
                color=colour,
                capsize=2,
                lw=0.8,
                label=f"{label}: C_{{κ|0}}",
            )
            with np.errstate(invalid="ignore"):
                mean = np.nanmean(np.where(np.isfinite(rate), rate, np.nan), axis=0)
            ax.plot(k, mean, "-", color=colour, lw=1, alpha=0.7, label="mean over t of C_{t+κ|t}")
        if level is not None:
            ax.axhline(level, color="black", ls="--", lw=1, label=f"guaranteed {level:.4g}")
        ax.set_xlabel("κ (steps ahead)" + (f", Δ = {dt:g} s" if dt else ""))
        ax.set_ylabel("episodes inside the region (rate)")
        ax.set_ylim(top=1.0005)
        ax.legend(fontsize=6, loc="lower left")
        ax.set_title(
            "per-region level: " + ("none" if level is None else f"{level:.4g}"), fontsize=9
        )
    return svg(fig)


def costs(cells: Sequence[Any]) -> str:
    """The distribution of the paper's J = Σ v² per cell: box plots of the episodes'
    costs where the study recorded them, else the mean ± 1.96 SEM and the median."""
    from matplotlib.lines import Line2D

    fig, ax = _forest(len(cells))
    for y, c in enumerate(cells):
        colour = verdict_colour(c.verdict)
        if c.records is not None:
            J = c.records["cost"]
            ax.boxplot(
                J,
                positions=[y],
                **_horizontal(),
                widths=0.5,
                manage_ticks=False,
                flierprops={"ms": 2, "mec": colour},
                medianprops={"color": colour},
            )
            ax.plot(J.mean(), y, "D", mfc="white", mec="black", ms=4)
        else:
            a = c.metrics.cost.all
            if a.mean is None:
                continue
            half = 1.96 * (a.sem or 0.0)
            ax.plot([a.mean - half, a.mean + half], [y, y], color=colour, lw=2)
            ax.plot(a.mean, y, "D", mfc="white", mec="black", ms=4)
            ax.plot(a.median, y, "x", color=colour, ms=6)
    ax.set_yticks(range(len(cells)), [c.name for c in cells], fontsize=8)
    ax.set_xlabel("cost J = Σ v² of the executed trajectory (all episodes)")
    handles = [
        Line2D([], [], marker="D", mfc="white", mec="black", ls="none", label="mean"),
        Line2D([], [], color="0.3", lw=2, label="box: quartiles (recorded episodes)"),
        Line2D(
            [], [], marker="x", color="0.3", ls="none", label="median (not recorded: ± 1.96 SEM)"
        ),
    ]
    fig.legend(handles=handles, fontsize=7, loc="outside lower center", ncol=len(handles))
    return svg(fig)


def heatmap(region: Any) -> str:
    """A table of radii C (m) as a heat map; undefined or infinite cells grey."""
    plt = _plt()
    C = region.C
    rows, cols = C.shape
    fig, ax = plt.subplots(
        figsize=(min(0.32 * cols + 2.2, 9.0), min(0.24 * rows + 1.4, 7.0)), layout="constrained"
    )
    cmap = plt.get_cmap("viridis").with_extremes(bad="0.8")
    im = ax.imshow(
        np.ma.masked_invalid(C),
        cmap=cmap,
        aspect="auto",
        interpolation="nearest",
        extent=(0.5, cols + 0.5, rows - 0.5, -0.5),
    )
    fig.colorbar(im, ax=ax, label="C (m)")
    step = max(1, rows // 10)
    ax.set_yticks(range(0, rows, step), region.row_ticks[::step], fontsize=7)
    ax.set_ylabel(region.row_name)
    ax.set_xlabel(region.col_name)
    ax.tick_params(labelsize=7)
    ax.set_title(region.title, fontsize=8)
    return svg(fig)


def _finite(a: np.ndarray) -> np.ndarray:
    """``a`` with its non-finite entries (no agent present: no margin) as NaN."""
    return np.where(np.isfinite(a), a, np.nan)


def margin_timeline(rec: Mapping[str, Any], names: list[str]) -> str:
    """The worst episodes' margins over the mission: the continuous margin per interval
    (line) and at the samples (dots); below 0 the robot was within ε of an agent."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.0, 2.4), layout="constrained")
    mc, ms = _finite(rec["worst_margin"]), _finite(rec["worst_margin_at_samples"])
    tau = np.arange(1, mc.shape[1] + 1)
    for i, name in enumerate(names):
        ax.plot(tau - 0.5, mc[i], "-", color=f"C{i}", lw=1.2, label=f"{name}: continuous")
        ax.plot(tau, ms[i], "o", color=f"C{i}", ms=3)
    ax.axhline(0.0, color="#cf222e", lw=1, ls="--", label=f"ε = {float(rec['eps']):g} m reached")
    ax.set_xlabel("mission step τ (dots: at the samples; line: over [τ−1, τ])")
    ax.set_ylabel("margin (m)")
    ax.legend(fontsize=6, loc="best")
    return svg(fig)
