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

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import study_script  # noqa: E402

from cpjax.studies import ShiftConfig, ShiftStudy  # noqa: E402

if __name__ == "__main__":
    sys.exit(study_script(__doc__, ShiftConfig, ShiftStudy, "shift", report=False))
