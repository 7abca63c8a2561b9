"""Helpers shared by the experiment scripts (timing)."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from pathlib import Path


def time_interleaved(fns: dict[str, Callable[[], object]], repeats: int) -> dict[str, dict]:
    """Time several callables in alternation, so that each sees the same machine load."""
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return {
        k: {
            "median_s": statistics.median(v),
            "min_s": min(v),
            "max_s": max(v),
            "repeats": repeats,
        }
        for k, v in times.items()
    }


ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / "cache"


def cached_orca(num: int, seed: int, cfg=None, progress: bool = True):
    """Scenario-1 recordings, generated once and cached under cache/ (git-ignored).

    Returns ``(traj, report)``: the report dict, plus ``goal_time`` f32[num, N] and
    ``min_dist`` f32[num] of each kept scene's whole walk (kept in a sidecar npz). The
    cache key holds num, seed and the config hash.
    """
    import hashlib
    import json

    from cpjax.data import Trajectories
    from cpjax.io import atomic_save_npz
    from cpjax.sim.circle_crossing import CircleCrossingConfig, generate_circle_crossing

    cfg = cfg or CircleCrossingConfig()
    h = hashlib.sha1(json.dumps(cfg.to_dict(), sort_keys=True).encode()).hexdigest()[:10]
    import numpy as np

    path = CACHE / f"orca_{num}_{seed}_{h}.npz"
    walk = path.with_name(path.stem + "_walk.npz")
    if path.exists() and walk.exists():
        traj = Trajectories.load(path)
        with np.load(walk, allow_pickle=False) as z:
            arrays = {k: z[k] for k in ("goal_time", "min_dist")}
        return traj, {**traj.meta["report"], **arrays}
    traj, report = generate_circle_crossing(num, seed, cfg, progress=progress)
    traj.save(path)
    atomic_save_npz(walk, goal_time=report.goal_time, min_dist=report.min_dist)
    return traj, {**report.to_dict(), "goal_time": report.goal_time, "min_dist": report.min_dist}


def study_script(doc: str, config_cls, study_cls, name: str, argv=None, report: bool = False):
    """The command line of a study script whose config has a scenario-1 ``base`` and
    ``test_episodes`` (the shift and adaptive studies): --quick, --out, --cache,
    --predictor, --test-episodes, --config, --quiet. Runs the study into
    results/NAME[_quick]/, prints its table (and, with ``report``, writes report.html)."""
    import argparse
    import dataclasses
    import logging

    from cpjax import configfile

    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None)
    ap.add_argument("--cache", default="cache")
    ap.add_argument("--predictor", choices=["cv", "lstm", "social_lstm"], default=None)
    ap.add_argument("--test-episodes", type=int, default=None)
    ap.add_argument("--config", default=None, help=f"a {config_cls.__name__} TOML (config.toml)")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    if args.config and args.quick:
        ap.error("--config and --quick both choose the config; give one.")
    if args.config:
        cfg = configfile.load(config_cls, args.config)
    else:
        cfg = config_cls.quick() if args.quick else config_cls()
    if args.predictor:
        cfg = dataclasses.replace(cfg, base=dataclasses.replace(cfg.base, predictor=args.predictor))
    if args.test_episodes:
        cfg = dataclasses.replace(cfg, test_episodes=args.test_episodes)
    out = args.out or f"results/{name}{'_quick' if args.quick else ''}"
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, format="%(message)s")
    study_cls(cfg).run(out, args.cache, progress=not args.quiet)
    print(Path(out, "table.md").read_text())
    if report:
        from cpjax.report.html import write_report

        print(f"wrote {write_report(out)}")
    return 0
