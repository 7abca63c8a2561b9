"""Regions beyond the union bound on scenario-1 data, and ACI under a distribution shift.

1. Radius against horizon at t = 0 (τ = 1..20) and for the one-step regions, δ = 0.05,
   T = 20: Bonferroni (Theorem 1, δ/T per cell, all 2000 calibration recordings) against
   joint regions (one conformal quantile of max_τ R_τ/σ_τ) with simple (per-τ quantile)
   and optimised (LP) normalisers fitted on half of the calibration recordings and
   calibrated on the other half. Empirical joint coverage on the 500 test recordings,
   over repeated fit/calibration partitions.
2. Under shift: test scenes whose pedestrians walk 1.5x faster than in the calibration
   data. Fixed Bonferroni regions against ACI run over the stream of shifted episodes.

Writes results/regions/{regions.json, table.md, radius_vs_horizon.png, aci.png}.

    python experiments/regions.py [--predictor cv|CHECKPOINT_DIR] [--reps 10]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from cpjax.conformal import (
    aci,
    calibration_scores,
    coverage_from_scores,
    joint_table,
    table_from_scores,
)
from cpjax.data import split_indices
from cpjax.io import atomic_write_text, save_figure
from cpjax.predictors import load_predictor
from cpjax.provenance import provenance, write_json
from cpjax.sim.circle_crossing import CircleCrossingConfig
from cpjax.sim.orca import OrcaParams
from cpjax.studies.cache import StudyCache

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / "cache"


def ethucy_shift(root, pred, delta, gamma=0.005, window=500):
    """Fixed Bonferroni regions (calibrated on a benchmark's train scenes) against ACI over
    the held-out scene's windows in time order, per benchmark."""
    import json

    from cpjax.conformal import aci_stream
    from cpjax.data import Trajectories
    from cpjax.data.ethucy import BENCHMARKS, load_benchmark, read_scene, scene_grid, windows

    T = 12
    out = {}
    root = Path(root)
    splits = json.loads((root / "splits.json").read_text())["benchmarks"]
    for b in BENCHMARKS:
        tr = load_benchmark(root, b, "train", num_agents=3, stride=2)
        R_tr = np.asarray(calibration_scores(pred, tr, T, T)[0], np.float64)[:, 0, :]
        R_te, query = [], []
        for f in splits[b]["test"]:
            p, v, info = windows(scene_grid(read_scene(root / f)), 8, 12, 3)
            te = Trajectories(p, v, dt=0.4, t0=7)
            R_te.append(np.asarray(calibration_scores(pred, te, T, T)[0], np.float64)[:, 0, :])
            # one file after the other: offset the frames so time keeps increasing
            off = 0.0 if not query else float(np.max(query[-1])) + 1000.0
            query.append(np.array([i["split_frame"] for i in info]) + off)
        R_te, query = np.concatenate(R_te), np.concatenate(query)
        order = np.argsort(query, kind="stable")
        R_te, query = R_te[order], query[order]
        level = delta / T
        fixed = table_from_scores(R_tr[:, None, :], level, 1).C[0]  # per-τ 1 - δ/T quantile
        reveal = query[:, None] + 10.0 * np.arange(1, T + 1)[None, :]
        res = aci_stream(R_te, query, reveal, level, gamma, window, warmup=R_tr)
        out[b] = {
            "windows": int(len(R_te)),
            "fixed_per_tau": (R_te > fixed[None]).mean(0).tolist(),
            "fixed_per_tau_mean": float((R_te > fixed[None]).mean()),
            "fixed_joint": float((R_te > fixed[None]).any(1).mean()),
            "aci_per_tau": res.miscoverage().tolist(),
            "aci_per_tau_mean": float(np.nanmean(res.miscoverage())),
            "target_per_tau": level,
            "gamma": gamma,
        }
        print(
            f"ETH/UCY {b}: fixed {out[b]['fixed_per_tau_mean']:.4f} "
            f"ACI {out[b]['aci_per_tau_mean']:.4f} (target {level:.4f})",
            flush=True,
        )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--predictor", default="cv", help="cv or a checkpoint directory")
    ap.add_argument("--delta", type=float, default=0.05)
    ap.add_argument("--T", type=int, default=20)
    ap.add_argument("--reps", type=int, default=10, help="fit/calibration partitions")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ethucy", default=None, help="ETH/UCY folder: adds its shifted setting")
    ap.add_argument("--out", default=str(ROOT / "results/regions"))
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    delta, T = args.delta, args.T
    pred = load_predictor(args.predictor)

    data, _ = StudyCache(CACHE).orca(4500, args.seed)
    _, cal, test = data.split([2000, 2000, 500], seed=args.seed)
    R_cal, defined = calibration_scores(pred, cal, T, T)
    R_test, _ = calibration_scores(pred, test, T, T)
    R_cal, R_test = np.asarray(R_cal, np.float64), np.asarray(R_test, np.float64)

    bonf = table_from_scores(R_cal, delta, T, defined=defined)
    bonf_cov = coverage_from_scores(bonf, R_test)
    methods = {
        "bonferroni": {
            "C_t0": bonf.C[0].tolist(),
            "C_one_step": bonf.C[:, 0].tolist(),
            "joint_t0": [bonf_cov.joint_t0.rate],
            "one_step": [bonf_cov.one_step.rate],
        }
    }
    radii = {"bonferroni": [np.nanmean(bonf.C[0])]}
    radii_1 = {"bonferroni": [np.nanmean(bonf.C[:, 0])]}
    for name, norm in (("joint_simple", "quantile"), ("joint_lp", "lp")):
        m = {"C_t0": [], "C_one_step": [], "joint_t0": [], "one_step": []}
        radii[name], radii_1[name] = [], []
        for rep in range(args.reps):
            i_fit, i_cal = split_indices(len(cal), [1000, 1000], seed=1000 + rep)
            j0 = joint_table(R_cal[i_fit], R_cal[i_cal], delta, "t0", norm, defined)
            j1 = joint_table(R_cal[i_fit], R_cal[i_cal], delta, "one_step", norm, defined)
            m["C_t0"].append(j0.table.C[0].tolist())
            m["C_one_step"].append(j1.table.C[:, 0].tolist())
            m["joint_t0"].append(coverage_from_scores(j0.table, R_test).joint_t0.rate)
            m["one_step"].append(coverage_from_scores(j1.table, R_test).one_step.rate)
            radii[name].append(np.nanmean(j0.table.C[0]))
            radii_1[name].append(np.nanmean(j1.table.C[:, 0]))
        methods[name] = m

    def row(name):
        r0, r1 = np.mean(radii[name]), np.mean(radii_1[name])
        c0 = np.asarray(methods[name]["joint_t0"])
        c1 = np.asarray(methods[name]["one_step"])
        return {
            "mean_radius_t0_m": float(r0),
            "mean_radius_one_step_m": float(r1),
            "reduction_vs_bonferroni_t0": float(1 - r0 / np.mean(radii["bonferroni"])),
            "reduction_vs_bonferroni_one_step": float(1 - r1 / np.mean(radii_1["bonferroni"])),
            "joint_coverage_t0_mean": float(c0.mean()),
            "joint_coverage_t0_min": float(c0.min()),
            "one_step_coverage_mean": float(c1.mean()),
        }

    summary = {k: row(k) for k in methods}
    summary["bonferroni"]["joint_coverage_t0_interval"] = list(bonf_cov.joint_t0.interval)

    # --- ACI under shift: pedestrians 1.5x faster than in the calibration data ----------
    shift_cfg = CircleCrossingConfig(pref_speed=1.5, orca=OrcaParams(max_speed=1.5))
    shifted, _ = StudyCache(CACHE).orca(600, args.seed + 7, shift_cfg)
    R_shift, _ = calibration_scores(pred, shifted, T, T)
    R_shift = np.asarray(R_shift, np.float64)[:, 0, :]  # τ-step scores at t = 0: [M, T]
    fixed_mis = (R_shift > bonf.C[0][None]).mean(axis=0)
    fixed_joint = float((R_shift > bonf.C[0][None]).any(axis=1).mean())
    # a stream of episodes: each episode's τ-step score is revealed after the episode, so
    # every horizon has lag one episode: run ACI per horizon column
    level = delta / T  # per-horizon target, the same δ̄ as the Bonferroni cells
    aci_runs = [
        aci(R_shift[:, [k]], level, gamma=0.002, window=300, warmup=R_cal[:, 0, [k]])
        for k in range(T)
    ]
    aci_mis = np.array([r.miscoverage()[0] for r in aci_runs])
    shift = {
        "shift": "test pedestrians prefer 1.5 m/s (max 1.5) instead of 1.0 m/s",
        "episodes": int(R_shift.shape[0]),
        "per_horizon_target": level,
        "fixed_bonferroni_miscoverage_per_tau": fixed_mis.tolist(),
        "fixed_bonferroni_joint_miscoverage_t0": fixed_joint,
        "aci_miscoverage_per_tau": aci_mis.tolist(),
        "aci_mean_abs_error_to_target": float(np.mean(np.abs(aci_mis - level))),
        "note": (
            "ETH/UCY's shifted setting needs the ETH/UCY loader (issue 8), not yet in "
            "cpjax; this shift is made with our own simulator instead"
        ),
    }
    eth = ethucy_shift(args.ethucy, pred, delta) if args.ethucy else None
    if eth is not None:
        shift["note"] = "For real data, see the ETH/UCY shifted setting below"
    result = {
        "experiment": "regions",
        "ethucy_shift": eth,
        "predictor": pred.config(),
        "delta": delta,
        "T": T,
        "summary": summary,
        "methods": methods,
        "shift": shift,
        "provenance": provenance(vars(args), args.seed, time.perf_counter() - t_start),
    }
    write_json(out / "regions.json", result)

    tau = np.arange(1, T + 1)
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    ax[0].plot(tau, bonf.C[0], "k-o", ms=3, label="Bonferroni (δ/T per τ)")
    for name, style in (("joint_simple", "b-s"), ("joint_lp", "r-^")):
        ax[0].plot(
            tau,
            np.nanmean(np.array(methods[name]["C_t0"], float), 0),
            style,
            ms=3,
            label=f"{name.replace('_', ' ')} (mean of {args.reps} partitions)",
        )
    ax[0].set(
        xlabel="τ (steps of 1/8 s)",
        ylabel="C_{τ|0} (m)",
        title=f"regions at t = 0, δ = {delta}, T = {T}",
    )
    ax[0].legend()
    ax[0].grid(alpha=0.3)
    t = np.arange(T)
    ax[1].plot(t, bonf.C[:, 0], "k-o", ms=3, label="Bonferroni")
    for name, style in (("joint_simple", "b-s"), ("joint_lp", "r-^")):
        ax[1].plot(
            t,
            np.nanmean(np.array(methods[name]["C_one_step"], float), 0),
            style,
            ms=3,
            label=name.replace("_", " "),
        )
    ax[1].set(xlabel="t", ylabel="C_{t+1|t} (m)", title="one-step regions")
    ax[1].legend()
    ax[1].grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, out / "radius_vs_horizon.png", dpi=90)

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(tau, fixed_mis, "k-o", ms=3, label="fixed Bonferroni regions")
    ax.plot(tau, aci_mis, "g-s", ms=3, label="ACI")
    ax.axhline(level, color="gray", ls="--", label=f"target δ/T = {level:g}")
    ax.set(
        xlabel="τ", ylabel="miscoverage", yscale="log", title="under shift: pedestrians 1.5x faster"
    )
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, out / "aci.png", dpi=90)

    lines = [
        "# Regions beyond the union bound (scenario 1)",
        "",
        f"Predictor: {pred.config()['name']}. δ = {delta}, T = H = {T}. Bonferroni uses all "
        f"2000 calibration recordings; the joint regions fit σ on 1000 and calibrate q on "
        f"the other 1000 ({args.reps} seeded partitions). Coverage on 500 test recordings.",
        "",
        "| regions | mean C_{τ|0} (m) | vs Bonferroni | joint coverage at t = 0 (mean, min) | "
        "mean C_{t+1|t} (m) | vs Bonferroni | one-step joint coverage |",
        "|---|---|---|---|---|---|---|",
    ]
    for k, v in summary.items():
        d0 = -100 * v["reduction_vs_bonferroni_t0"]
        d1 = -100 * v["reduction_vs_bonferroni_one_step"]
        lines.append(
            f"| {k} | {v['mean_radius_t0_m']:.3f} | {d0:+.0f} % "
            f"| {v['joint_coverage_t0_mean']:.3f}, {v['joint_coverage_t0_min']:.3f} | "
            f"{v['mean_radius_one_step_m']:.4f} | {d1:+.0f} % | "
            f"{v['one_step_coverage_mean']:.3f} |"
        )
    lines += [
        "",
        f"Guaranteed joint coverage: ≥ {1 - delta:.2f} for every row.",
        "",
        "## Under shift (pedestrians 1.5x faster than in calibration)",
        "",
        f"Per-τ target miscoverage δ/T = {level:g}. Fixed Bonferroni regions: mean "
        f"per-τ miscoverage {fixed_mis.mean():.4f}, joint miscoverage at t = 0 "
        f"{fixed_joint:.3f} (promised ≤ {delta}). ACI (γ = 0.002, window 300) over "
        f"{R_shift.shape[0]} shifted episodes: mean per-τ miscoverage {aci_mis.mean():.4f} "
        f"(mean |error| to target {shift['aci_mean_abs_error_to_target']:.4f}).",
        "",
        shift["note"] + ".",
        "",
    ]
    if eth is not None:
        lines += [
            "## ETH/UCY shifted setting (calibrate on the train scenes, test on the held-out"
            " scene)",
            "",
            f"Constant velocity, 8 -> 12 samples, per-τ target δ/12 = {delta / 12:.4f}; ACI "
            "runs over the held-out scene's windows in time order, each τ-step score "
            "revealed only τ samples after its window's split frame.",
            "",
            "| benchmark | windows | fixed: mean per-τ miscoverage | fixed: joint miscoverage "
            "| ACI: mean per-τ miscoverage |",
            "|---|---|---|---|---|",
        ]
        for b, v in eth.items():
            lines.append(
                f"| {b} | {v['windows']} | {v['fixed_per_tau_mean']:.4f} | "
                f"{v['fixed_joint']:.3f} | {v['aci_per_tau_mean']:.4f} |"
            )
    lines += [
        "",
        f"Written by `experiments/regions.py` in {time.perf_counter() - t_start:.0f} s.",
        "",
    ]
    atomic_write_text(out / "table.md", "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
