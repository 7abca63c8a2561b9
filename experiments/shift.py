"""The shift study (see cpjax.studies.shift): scenario-1 regions on test pedestrians that
are faster (×1.25, ×1.5) or more numerous than in calibration, next to the exchangeable
control (×1.0), open and closed loop, plus closed-loop ablations (planner ε = 0, no
regions).

    python experiments/shift.py            # 500 episodes per level (~15 minutes, 2 cores)
    python experiments/shift.py --quick    # the quick split, 100 episodes per level

Writes results/shift/ (or results/shift_quick/): table.md, metrics.json, shift.png and
cells.jsonl (one line per finished cell; a rerun resumes). Data are cached in cache/.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys

from cpjax import configfile
from cpjax.studies import ShiftConfig, ShiftStudy


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None)
    ap.add_argument("--cache", default="cache")
    ap.add_argument("--predictor", choices=["cv", "lstm", "social_lstm"], default=None)
    ap.add_argument("--test-episodes", type=int, default=None)
    ap.add_argument("--config", default=None, help="a ShiftConfig TOML (the config.toml it wrote)")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    if args.config and args.quick:
        ap.error("--config and --quick both choose the config; give one.")
    if args.config:
        cfg = configfile.load(ShiftConfig, args.config)
    else:
        cfg = ShiftConfig.quick() if args.quick else ShiftConfig()
    if args.predictor:
        cfg = dataclasses.replace(cfg, base=dataclasses.replace(cfg.base, predictor=args.predictor))
    if args.test_episodes:
        cfg = dataclasses.replace(cfg, test_episodes=args.test_episodes)
    out = args.out or f"results/shift{'_quick' if args.quick else ''}"
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, format="%(message)s")
    ShiftStudy(cfg).run(out, args.cache, progress=not args.quiet)
    with open(f"{out}/table.md") as f:
        print(f.read())
    return 0


if __name__ == "__main__":
    sys.exit(main())
