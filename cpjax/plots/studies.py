"""The study-level panels (:mod:`cpjax.plots`): each draws the cells' metrics as the
study wrote them, with the labels and levels passed in, and saves a PNG."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cpjax.types import Mode

if TYPE_CHECKING:
    from cpjax.episodes.metrics import Metrics


def _m(row: Mapping[str, Any]) -> Metrics:
    """A study row's metrics, typed (:class:`~cpjax.episodes.metrics.Metrics`)."""
    from cpjax.episodes.metrics import Metrics

    return Metrics.from_json(row["metrics"])


def sweep_panels(rows: Sequence[Mapping[str, Any]], path: Path) -> None:
    """The δ × H sweep's three panels against δ, one line per (mode, H): the violation
    rate, the coverage of the theorem's event and the mean cost, with 95 % bands (rows:
    the sweep's cells, each with mode, H, delta and metrics)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cpjax.io import save_figure

    fig, axes = plt.subplots(1, 3, figsize=(14, 4.0))
    groups: dict[tuple, list] = {}
    for r in rows:
        groups.setdefault((r["mode"], r["H"]), []).append(r)
    ax = axes[0]
    for (mode, H), rs in sorted(groups.items()):
        rs = sorted(rs, key=lambda r: r["delta"])
        label = f"open loop (H = {H})" if mode == Mode.OPEN else f"closed loop, H = {H}"
        _band(ax, rs, [_m(r).violations for r in rs], mode, label)
    ds = sorted({r["delta"] for r in rows})
    ax.plot(ds, ds, "k:", label="y = δ (the bound)")
    ax.set_xlabel("δ")
    ax.set_ylabel("violation rate (95 % CI band)")
    ax.set_title("violations (continuous margin)")
    ax.legend(fontsize=7)
    ax = axes[1]
    for (mode, H), rs in sorted(groups.items()):
        rs = sorted(rs, key=lambda r: r["delta"])
        key = "joint_t0" if mode == Mode.OPEN else "one_step"
        label = "open loop, t = 0 event" if mode == Mode.OPEN else f"closed loop H = {H}, one-step"
        _band(ax, rs, [getattr(_m(r).coverage, key) for r in rs], mode, label)
    ax.plot(ds, [1 - x for x in ds], "k:", label="guarantee 1 − δ")
    ax.set_xlabel("δ")
    ax.set_ylabel("coverage of the theorem's event")
    ax.set_title("coverage event (95 % CI band)")
    ax.legend(fontsize=7)
    ax = axes[2]
    for (mode, H), rs in sorted(groups.items()):
        rs = sorted(rs, key=lambda r: r["delta"])
        label = f"open loop (H = {H})" if mode == Mode.OPEN else f"closed loop, H = {H}"
        ax.plot(
            [r["delta"] for r in rs],
            [_m(r).cost.all.mean for r in rs],
            ("--" if mode == Mode.OPEN else "-") + "o",
            label=label,
        )
    ax.set_xlabel("δ")
    ax.set_ylabel("mean J = Σ v² (all episodes)")
    ax.set_title("cost")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def _band(ax, rows, estimates, mode, label) -> None:
    """One line of rates against δ (``rows`` sorted by δ, ``estimates`` their
    rates with ``rate`` and ``ci95``) with its 95 % band; dashed for the open loop."""
    d = np.array([r["delta"] for r in rows])
    rate = np.array([e.rate for e in estimates])
    lo = np.array([e.ci95[0] for e in estimates])
    hi = np.array([e.ci95[1] for e in estimates])
    (line,) = ax.plot(d, rate, ("--" if mode == Mode.OPEN else "-") + "o", label=label)
    ax.fill_between(d, lo, hi, color=line.get_color(), alpha=0.15)


def shift_panels(
    levels: Sequence[str],
    controllers: Sequence[str],
    label_of: Callable[[str], str],
    delta: float,
    eps: float,
    cells: Any,
    path: Path,
) -> None:
    """The shift study's two panels per test distribution (``levels``, in order): the
    coverage of each controller's event and its violation rate at ``eps``, with 95 %
    intervals; ``controllers`` gives the order of the known ones (others follow, sorted)
    and ``label_of`` their names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cpjax.io import save_figure

    names = list(levels)
    x = np.arange(len(names))
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.2))
    order = list(controllers) + sorted({r["controller"] for r in cells} - set(controllers))
    ctrls = sorted({r["controller"] for r in cells}, key=order.index)
    width = 0.8 / len(ctrls)
    for panel, key in ((0, "coverage_event"), (1, "violations")):
        ax = axes[panel]
        for i, c in enumerate(ctrls):
            rows = [
                next(r for r in cells if r["level"] == n and r["controller"] == c) for n in names
            ]
            est = [getattr(_m(r), key) for r in rows]
            rate = np.array([e.rate for e in est])
            lo = np.array([e.ci95[0] for e in est])
            hi = np.array([e.ci95[1] for e in est])
            xs = x + (i - (len(ctrls) - 1) / 2) * width
            ax.errorbar(
                xs, rate, yerr=[rate - lo, hi - rate], fmt="o", capsize=3, label=label_of(c)
            )
        if key == "coverage_event":
            ax.axhline(1 - delta, color="k", ls=":", label="guarantee 1 − δ")
            ax.set_ylabel("episodes inside the theorem's coverage event")
            ax.set_title("coverage of the controller's event (95 % CI)")
        else:
            ax.axhline(delta, color="k", ls=":", label="δ")
            ax.set_ylabel(f"violation rate at ε = {eps:g} m")
            ax.set_title("violations, continuous margin (95 % CI)")
        ax.set_xticks(x, names, fontsize=8)
        ax.set_xlabel("test distribution")
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def adaptive_bars(
    conditions: Sequence[str],
    policies: Sequence[str],
    labels: Mapping[str, str],
    delta: float,
    T: int,
    cells: Any,
    path: Path,
) -> None:
    """Violation rate, one-step miscoverage and cost per region policy across conditions
    (``cells``: the adaptive study's rows, whose "planner" field names the policy)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cpjax.io import save_figure

    conds = list(conditions)
    x = np.arange(len(conds))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    width = 0.8 / len(policies)
    for i, p in enumerate(policies):
        rows = {r["condition"]: r for r in cells if r["planner"] == p}
        ms = [_m(rows[c]) for c in conds]
        off = x - 0.4 + width * (i + 0.5)
        for ax, get in (
            (axes[0], lambda m: m.violations),
            (axes[1], lambda m: m.miscoverage_used.one_step),
        ):
            rate = np.array([get(m).rate for m in ms])
            lo = np.array([get(m).ci95[0] for m in ms])
            hi = np.array([get(m).ci95[1] for m in ms])
            ax.bar(off, rate, width, label=labels[p], yerr=[rate - lo, hi - rate], capsize=2)
        axes[2].bar(off, [m.cost.all.mean for m in ms], width, label=labels[p])
    axes[0].axhline(delta, color="k", ls=":", label="δ (the bound)")
    axes[0].set_title("violation rate (continuous margin, 95 % CI)")
    axes[1].axhline(delta / T, color="k", ls=":", label="target δ/T")
    axes[1].set_title("one-step miscoverage of the radii used")
    axes[1].set_yscale("symlog", linthresh=1e-3)
    axes[2].set_title("mean cost J = Σ v²")
    # every episode's J: a mean wherever the cell has episodes (None only where n = 0)
    costs = [c for c in (_m(r).cost.all.mean for r in cells) if c is not None]
    axes[2].set_ylim(0.95 * min(costs), None)
    for ax in axes:
        ax.set_xticks(x, conds, fontsize=8)
    axes[0].legend(fontsize=7)
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def regions_radii(
    bonferroni: np.ndarray,
    joint: Mapping[str, tuple[np.ndarray, np.ndarray]],
    reps: int,
    delta: float,
    path: Path,
) -> None:
    """The regions study's radii: C_{τ|0} against τ (left) and the one-step C_{t+1|t}
    against t (right), Bonferroni's (``bonferroni``: its table's C f64[T, H]) beside each
    joint method's (``joint``: name → (C_{τ|0} f64[reps, H], C_{t+1|t} f64[reps, T]) of
    its ``reps`` partitions, drawn as their mean)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cpjax.io import save_figure

    T, H = bonferroni.shape
    styles = ("b-s", "r-^", "g-v", "m-d")
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    ax[0].plot(np.arange(1, H + 1), bonferroni[0], "k-o", ms=3, label="Bonferroni (δ/T per τ)")
    for (name, (c0, _)), style in zip(joint.items(), styles, strict=False):
        ax[0].plot(
            np.arange(1, H + 1),
            np.nanmean(np.asarray(c0, float), 0),
            style,
            ms=3,
            label=f"{name.replace('_', ' ')} (mean of {reps} partitions)",
        )
    ax[0].set(
        xlabel="τ (steps of 1/8 s)",
        ylabel="C_{τ|0} (m)",
        title=f"regions at t = 0, δ = {delta}, T = {T}",
    )
    ax[0].legend()
    ax[0].grid(alpha=0.3)
    ax[1].plot(np.arange(T), bonferroni[:, 0], "k-o", ms=3, label="Bonferroni")
    for (name, (_, c1)), style in zip(joint.items(), styles, strict=False):
        ax[1].plot(
            np.arange(T),
            np.nanmean(np.asarray(c1, float), 0),
            style,
            ms=3,
            label=name.replace("_", " "),
        )
    ax[1].set(xlabel="t", ylabel="C_{t+1|t} (m)", title="one-step regions")
    ax[1].legend()
    ax[1].grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=90)
    plt.close(fig)


def regions_shift(
    fixed: np.ndarray, aci: np.ndarray, target: float, speed: float, path: Path
) -> None:
    """The regions study's shift: the per-τ miscoverage f64[H] of the fixed Bonferroni
    regions (``fixed``) and of ACI (``aci``) on the shifted episodes, against the per-τ
    ``target`` δ/T (``speed``: the shift's factor on the pedestrians' speed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cpjax.io import save_figure

    tau = np.arange(1, len(fixed) + 1)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(tau, fixed, "k-o", ms=3, label="fixed Bonferroni regions")
    ax.plot(tau, aci, "g-s", ms=3, label="ACI")
    ax.axhline(target, color="gray", ls="--", label=f"target δ/T = {target:g}")
    ax.set(
        xlabel="τ",
        ylabel="miscoverage",
        yscale="log",
        title=f"under shift: pedestrians {speed:g}x faster",
    )
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=90)
    plt.close(fig)


def ethucy_radii(
    curves: Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray]]],
    delta: float,
    path: Path,
) -> None:
    """The ETH/UCY study's radii C_{τ|0} against τ, one panel per benchmark (``curves``:
    benchmark → predictor → (the exchangeable halves' mean C_{τ|0} f64[H], the shifted
    C_{τ|0} f64[H]), H = the predicted samples), each predictor's exchangeable radii
    solid and its shifted radii dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cpjax.io import save_figure

    benches = list(curves)
    fig, axes = plt.subplots(1, len(benches), figsize=(4 * len(benches), 3.6), sharey=True)
    axes = np.atleast_1d(axes)
    colours = ("k", "b", "r", "g", "m")
    for ax, b in zip(axes, benches, strict=True):
        for (name, (ex, sh)), c in zip(curves[b].items(), colours, strict=False):
            tau = np.arange(1, len(ex) + 1)
            ax.plot(tau, ex, c + "-", label=f"{name} (exch.)")
            ax.plot(tau, sh, c + ":", label=f"{name} (shifted)")
        ax.set(title=b, xlabel="τ (0.4 s steps)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(f"C_{{τ|0}} (m), δ = {delta}")
    axes[-1].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=80)
