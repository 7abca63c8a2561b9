"""The adaptive study (see cpjax.studies.adaptive): region policies in the closed loop —
the paper's Bonferroni table, a joint (LP) table, ACI (ACP-MPC) and a constant
inflation — under exchangeable, faster (×1.25, ×1.5) and reactive test pedestrians.

    python experiments/adaptive.py            # 500 episodes per cell
    python experiments/adaptive.py --quick    # the quick split, 100 episodes per cell

Writes results/adaptive/ (or results/adaptive_quick/): table.md, metrics.json,
adaptive.png, cells.jsonl (one line per finished cell; a rerun resumes), episodes/ (the
report's per-episode records) and report.html. Data are cached in cache/.
"""

import sys

from cpjax.cli import main

if __name__ == "__main__":  # the same as `cpjax reproduce adaptive [--quick ...]`
    sys.exit(main(["reproduce", "adaptive", *sys.argv[1:]]))
