"""Scenario 2 of the paper on cpjax's intersection simulator (see cpjax.studies.scenario2).

    python experiments/scenario2.py            # 2600 scenes, 1000/1500/100
    python experiments/scenario2.py --quick    # < 5 minutes: 840 scenes, 200/600/40
    python experiments/scenario2.py --recordings my_carla.csv   # your own recordings

Writes results/scenario2/ (or results/scenario2_quick/): table.md, metrics.json,
fig5_snapshots.png. Same as ``cpjax reproduce scenario2 [--quick]``.
"""

from __future__ import annotations

import sys

from cpjax.cli import main

if __name__ == "__main__":
    sys.exit(main(["reproduce", "scenario2", *sys.argv[1:]]))
