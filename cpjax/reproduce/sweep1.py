"""The δ × H sweep on scenario 1 (data and predictor as in :mod:`.scenario1`)."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

from cpjax import configfile
from cpjax.io import atomic_write_text, save_figure
from cpjax.reproduce.scenario1 import Scenario1Config, load_data, load_predictor

DELTAS = (0.01, 0.05, 0.1, 0.2)
HORIZONS = (5, 10, 20)


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """A δ × H sweep: the scenario-1 study it runs on, and its grid (every δ in (0, 1),
    every H ≥ 1). Written as config.toml beside the sweep's results."""

    scenario: Scenario1Config = Scenario1Config()
    deltas: tuple[float, ...] = DELTAS
    horizons: tuple[int, ...] = HORIZONS

    def __post_init__(self):
        for d in self.deltas:
            if not 0 < d < 1:
                raise ValueError(f"SweepConfig.deltas: every δ must be in (0, 1); got {d}.")
        for H in self.horizons:
            if int(H) != H or H < 1:
                raise ValueError(f"SweepConfig.horizons: every H must be >= 1; got {H}.")
        if not self.deltas or not self.horizons:
            raise ValueError("SweepConfig needs at least one δ and one H.")


def run(
    cfg: Scenario1Config,
    out_dir: str | Path,
    cache_dir: str | Path = "cache",
    deltas=None,
    horizons=None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    from cpjax.episodes.sweep import read_cells, run_sweep
    from cpjax.provenance import provenance, write_json

    start = time.perf_counter()
    deltas = DELTAS if deltas is None else tuple(deltas)
    horizons = HORIZONS if horizons is None else tuple(horizons)
    out_dir, cache_dir = Path(out_dir), Path(cache_dir)
    train_set, cal, test = load_data(cfg, cache_dir, progress)
    predictor, pinfo = load_predictor(cfg, train_set, cache_dir, progress)
    jsonl = out_dir / "scenario1_delta_H.jsonl"
    resumed = len(read_cells(jsonl))  # cells a previous run left in the file (not redone)
    rows = run_sweep(
        cfg.mpc,
        predictor,
        cal,
        test,
        np.array(cfg.x0),
        np.array(cfg.goal),
        T=cfg.T,
        deltas=deltas,
        horizons=horizons,
        modes=("closed", "open"),
        out=jsonl,
        solver=cfg.solver,
        workers=cfg.workers,
        processes=cfg.processes,
        progress=progress,
        extra={"predictor": pinfo["name"]},
    )
    plot(rows, out_dir / "scenario1_delta_H.png")
    atomic_write_text(out_dir / "scenario1_delta_H.md", markdown(rows, cfg))
    sweep = SweepConfig(cfg, tuple(deltas), tuple(horizons))
    atomic_write_text(out_dir / "config.toml", configfile.dumps(sweep))  # --config reruns it
    write_json(
        out_dir / "scenario1_delta_H_provenance.json",
        provenance(
            {
                **cfg.to_dict(),
                "deltas": list(deltas),
                "horizons": list(horizons),
                # a resumed run's wall time covers only the cells it computed
                "cells": len(rows),
                "cells_resumed_from_file": resumed,
            },
            cfg.seed,
            time.perf_counter() - start,
        ),
    )
    return rows


def markdown(rows, cfg) -> str:
    from cpjax.episodes.metrics import fmt_rate, guarantee_text, reason_line
    from cpjax.episodes.safety import episodes_to_certify

    eps = cfg.mpc.eps
    lines = [
        "# Scenario 1: δ × H sweep",
        "",
        f"{cfg.split[2]} test episodes per cell, {cfg.split[1]} calibration recordings, "
        "predictor " + rows[0].get("predictor", "?") + f", safety distance ε = {eps:g} m. "
        "Violations: episodes where the robot came within ε of a pedestrian at some instant "
        "(continuous margin, linear motion between samples; 95 % Clopper–Pearson interval; "
        "bound δ); “at samples”: at τ = 1..T only. One-step: the event Theorem 3 (closed "
        "loop) rests on, every C_{t+1|t} holding; t = 0: every C_{τ|0}, τ ≤ H, holding "
        "(Theorem 2's event for the open loop; with H < T it covers τ ≤ H only, guaranteed "
        "1 − H·δ/T). Slack / fallback: episodes that applied a plan using region slack / "
        "ran a fallback step. Cost: the paper's J = Σ v² over all episodes (the headline) "
        "and over those that reached the goal. Certify: violation-free episodes needed to "
        "certify “rate ≤ δ” at 95 % (n ≥ ln 0.05 / ln(1 − δ)) against this cell's.",
        "",
        "| mode | δ | H | violations (95 % CI) | at samples | one-step coverage | "
        "t = 0 coverage | slack ep. | fallback ep. | goal | cost J all | cost J goal | "
        "certify: need / have | verdict |",
        "|" + "---|" * 14,
    ]
    for r in rows:
        m = r["metrics"]
        cov = m["coverage"]
        c0, c1 = cov["joint_t0"], cov["one_step"]
        cert = m["certification"]
        ca, cg = m["cost"]["all"]["mean"], m["cost"]["goal_reached"]["mean"]
        lines.append(
            f"| {r['mode']} | {r['delta']} | {r['H']} | {fmt_rate(m['violations'])} | "
            f"{m['violations_at_samples']['count']} | {c1['covered']}/{c1['total']} "
            f"({guarantee_text(c1['guaranteed'])}) | {c0['covered']}/{c0['total']} "
            f"({guarantee_text(c0['guaranteed'])}) | {m['episodes_with_slack']['count']} | "
            f"{m['episodes_with_fallback']['count']} | {m['goal_reached']['count']}/"
            f"{m['episodes']} | {'—' if ca is None else f'{ca:.1f}'} | "
            f"{'—' if cg is None else f'{cg:.1f}'} | {episodes_to_certify(r['delta'])} / "
            f"{cert['violation_free_episodes']} | {m['verdict']['value']} |"
        )
    lines += ["", "Verdict reasons per cell:", ""]
    for r in rows:
        lines.append(reason_line(f"{r['mode']}, δ = {r['delta']}, H = {r['H']}", r["metrics"]))
    return "\n".join(lines) + "\n"


def plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4.0))
    groups: dict[tuple, list] = {}
    for r in rows:
        groups.setdefault((r["mode"], r["H"]), []).append(r)
    ax = axes[0]
    for (mode, H), rs in sorted(groups.items()):
        rs = sorted(rs, key=lambda r: r["delta"])
        d = np.array([r["delta"] for r in rs])
        v = [r["metrics"]["violations"] for r in rs]
        rate = np.array([x["rate"] for x in v])
        lo = np.array([x["ci95"][0] for x in v])
        hi = np.array([x["ci95"][1] for x in v])
        label = f"open loop (H = {H})" if mode == "open" else f"closed loop, H = {H}"
        (line,) = ax.plot(d, rate, ("--" if mode == "open" else "-") + "o", label=label)
        ax.fill_between(d, lo, hi, color=line.get_color(), alpha=0.15)
    ds = sorted({r["delta"] for r in rows})
    ax.plot(ds, ds, "k:", label="y = δ (the bound)")
    ax.set_xlabel("δ")
    ax.set_ylabel("violation rate (95 % CI band)")
    ax.set_title("violations (continuous margin)")
    ax.legend(fontsize=7)
    ax = axes[1]
    for (mode, H), rs in sorted(groups.items()):
        rs = sorted(rs, key=lambda r: r["delta"])
        key = "joint_t0" if mode == "open" else "one_step"
        c = [r["metrics"]["coverage"][key] for r in rs]
        d = [r["delta"] for r in rs]
        label = "open loop, t = 0 event" if mode == "open" else f"closed loop H = {H}, one-step"
        (line,) = ax.plot(
            d, [x["rate"] for x in c], ("--" if mode == "open" else "-") + "o", label=label
        )
        ax.fill_between(
            d,
            [x["ci95"][0] for x in c],
            [x["ci95"][1] for x in c],
            color=line.get_color(),
            alpha=0.15,
        )
    ax.plot(ds, [1 - x for x in ds], "k:", label="guarantee 1 − δ")
    ax.set_xlabel("δ")
    ax.set_ylabel("coverage of the theorem's event")
    ax.set_title("coverage event (95 % CI band)")
    ax.legend(fontsize=7)
    ax = axes[2]
    for (mode, H), rs in sorted(groups.items()):
        rs = sorted(rs, key=lambda r: r["delta"])
        label = f"open loop (H = {H})" if mode == "open" else f"closed loop, H = {H}"
        ax.plot(
            [r["delta"] for r in rs],
            [r["metrics"]["cost"]["all"]["mean"] for r in rs],
            ("--" if mode == "open" else "-") + "o",
            label=label,
        )
    ax.set_xlabel("δ")
    ax.set_ylabel("mean J = Σ v² (all episodes)")
    ax.set_title("cost")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
