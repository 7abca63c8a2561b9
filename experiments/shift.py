"""The shift study (see cpjax.studies.shift): scenario-1 regions on test pedestrians that
are faster (×1.25, ×1.5) or more numerous than in calibration, next to the exchangeable
control (×1.0), open and closed loop, plus closed-loop ablations (planner ε = 0, no
regions).

    python experiments/shift.py            # 500 episodes per level (~15 minutes, 2 cores)
    python experiments/shift.py --quick    # the quick split, 100 episodes per level

Writes results/shift/ (or results/shift_quick/): table.md, metrics.json, shift.png and
cells.jsonl (one line per finished cell; a rerun resumes). Data are cached in cache/.
"""

import sys

from cpjax.cli import main

if __name__ == "__main__":  # the same as `cpjax reproduce shift [--quick ...]`
    sys.exit(main(["reproduce", "shift", *sys.argv[1:]]))
