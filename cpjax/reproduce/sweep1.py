"""The δ × H sweep on scenario 1 (data and predictor as in :mod:`.scenario1`)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from cpjax.io import atomic_write_text, save_figure
from cpjax.reproduce.scenario1 import Scenario1Config, load_data, load_predictor

DELTAS = (0.01, 0.05, 0.1, 0.2)
HORIZONS = (5, 10, 20)


def run(
    cfg: Scenario1Config,
    out_dir: str | Path,
    cache_dir: str | Path = "cache",
    deltas=DELTAS,
    horizons=HORIZONS,
    progress: bool = True,
) -> list[dict[str, Any]]:
    from cpjax.eval.sweep import read_cells, run_sweep
    from cpjax.provenance import provenance, write_json

    start = time.perf_counter()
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
    lines = [
        "# Scenario 1: δ × H sweep",
        "",
        f"{cfg.split[2]} test episodes per cell, {cfg.split[1]} calibration recordings, "
        "predictor " + rows[0].get("predictor", "?") + ". Violations: episodes with c < 0 "
        "against the actual agents (bound δ); infeasible: solves that failed (fallback); "
        "slack: solves whose plan used region slack.",
        "",
        "| mode | δ | H | violations | infeasible steps | slack steps | goal reached | "
        "cost mean (goal reached) | coverage t=0 | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        m = r["metrics"]
        c0 = m["coverage"]["joint_t0"]
        lines.append(
            f"| {r['mode']} | {r['delta']} | {r['H']} | {m['violations']['count']}/"
            f"{m['violations']['n']} | {m['infeasible_steps']['rate']:.4f} | "
            f"{m['slack_steps']['count']} | {m['goal_reached']['count']}/{m['episodes']} | "
            f"{m['cost_goal_reached']['mean']:.1f} | {c0['covered']}/"
            f"{c0['total']} | {m['verdict'].split(':')[0]} |"
        )
    return "\n".join(lines) + "\n"


def plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    keys = [
        ("violation rate", lambda m: m["violations"]["rate"]),
        ("infeasible-step rate", lambda m: m["infeasible_steps"]["rate"]),
        ("mean cost J (episodes reaching the goal)", lambda m: m["cost_goal_reached"]["mean"]),
    ]
    groups: dict[tuple, list] = {}
    for r in rows:
        groups.setdefault((r["mode"], r["H"]), []).append(r)
    for ax, (name, get) in zip(axes, keys, strict=True):
        for (mode, H), rs in sorted(groups.items()):
            rs = sorted(rs, key=lambda r: r["delta"])
            style = "--" if mode == "open" else "-"
            label = f"open loop (H = {H})" if mode == "open" else f"closed loop, H = {H}"
            ax.plot(
                [r["delta"] for r in rs], [get(r["metrics"]) for r in rs], style + "o", label=label
            )
        if name == "violation rate":
            d = sorted({r["delta"] for r in rows})
            ax.plot(d, d, "k:", label="bound δ")
        ax.set_xlabel("δ")
        ax.set_title(name)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
