"""Data report for scenario 1: statistics and a figure of the ORCA circle-crossing scenes.

Generates the 4500 scenario-1 recordings (seed 0, cached under cache/), and writes
results/data/orca_stats.json (speed distribution, path length, minimum pairwise
distance, rejected fraction) and results/data/orca_scenes.png (20 sample scenes).

    python experiments/orca_data.py [--num 4500] [--seed 0]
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

from cpjax.io import save_figure
from cpjax.provenance import provenance, write_json
from cpjax.sim.circle_crossing import CircleCrossingConfig
from cpjax.studies.cache import StudyCache

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / "cache"


def describe(x: np.ndarray) -> dict:
    q = np.percentile(x, [1, 5, 25, 50, 75, 95, 99])
    return {
        "mean": float(x.mean()),
        "std": float(x.std()),
        "min": float(x.min()),
        "max": float(x.max()),
        "percentiles": dict(
            zip(["p1", "p5", "p25", "p50", "p75", "p95", "p99"], map(float, q), strict=True)
        ),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num", type=int, default=4500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "results/data"))
    args = ap.parse_args(argv)
    start = time.perf_counter()
    cfg = CircleCrossingConfig()
    traj, report = StudyCache(CACHE).orca(args.num, args.seed, cfg)
    goal_time, min_dist = report.pop("goal_time"), report.pop("min_dist")

    pos = traj.pos  # [K, S, N, 2]
    step = np.linalg.norm(np.diff(pos, axis=1), axis=-1)  # [K, S-1, N]
    speed = step / traj.dt
    path_len = step.sum(axis=1)  # per agent over the recording
    d = np.linalg.norm(pos[:, :, :, None] - pos[:, :, None, :], axis=-1)
    d = d + np.eye(pos.shape[2]) * 1e9
    min_pair_rec = d.min(axis=(1, 2, 3))
    stats = {
        "num_recordings": traj.num_recordings,
        "agents": traj.num_agents,
        "samples": traj.num_steps,
        "dt_s": traj.dt,
        "generation": report,
        "rejected_fraction": report["rejected_fraction"],
        "speed_m_per_s": describe(speed.ravel()),
        "path_length_in_recording_m": describe(path_len.ravel()),
        "min_pair_distance_in_recording_m": describe(min_pair_rec),
        "min_pair_distance_whole_walk_m": describe(min_dist),
        "time_to_goal_s": describe(goal_time.ravel()),
        "contact_distance_2r_m": 2 * cfg.orca.radius,
        "provenance": provenance(
            {"num": args.num, "config": cfg.to_dict()}, args.seed, time.perf_counter() - start
        ),
    }
    out = Path(args.out)
    write_json(out / "orca_stats.json", stats)

    fig, axes = plt.subplots(4, 5, figsize=(15, 12), sharex=True, sharey=True)
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple"]
    for ax, k in zip(axes.ravel(), range(20), strict=True):
        for j in range(traj.num_agents):
            c = colors[j % len(colors)]
            p = pos[k, :, j]
            ax.plot(p[: traj.t0 + 1, 0], p[: traj.t0 + 1, 1], color=c, lw=1, ls=":")
            ax.plot(p[traj.t0 :, 0], p[traj.t0 :, 1], color=c, lw=1.5)
            ax.plot(*p[0], "o", color=c, ms=4)
            ax.plot(*p[-1], ">", color=c, ms=5)
            ax.add_patch(plt.Circle(p[-1], cfg.orca.radius, color=c, alpha=0.2))
        ax.set_aspect("equal")
        ax.set_xlim(-5, 5)
        ax.set_ylim(-5, 5)
        ax.set_title(f"scene {k}", fontsize=9)
        ax.grid(alpha=0.3)
    fig.suptitle(
        "ORCA circle crossing (scenario 1): dotted = 20 history samples, solid = mission "
        "t = 0..20, Δ = 1/8 s; o start, > last sample, disc = radius 0.3 m"
    )
    fig.tight_layout()
    save_figure(fig, out / "orca_scenes.png", dpi=80)
    print(f"wrote {out / 'orca_stats.json'} and {out / 'orca_scenes.png'}")
    print(
        f"speed median {stats['speed_m_per_s']['percentiles']['p50']:.2f} m/s, "
        f"min pair distance {stats['min_pair_distance_whole_walk_m']['min']:.3f} m, "
        f"rejected {100 * stats['rejected_fraction']:.2f} %"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
