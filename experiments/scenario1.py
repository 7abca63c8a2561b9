"""Scenario 1 of the paper, end to end (see cpjax.studies.scenario1).

    python experiments/scenario1.py            # the full run: 4500 recordings, social LSTM
    python experiments/scenario1.py --quick    # < 5 minutes: 1200 recordings, plain LSTM

Writes results/scenario1/ (or results/scenario1_quick/): table.md, metrics.json,
fig2_scores.png, fig3_snapshots.png, episode.gif. Data and checkpoints are cached in
cache/ (git-ignored). The same as ``cpjax reproduce scenario1 [--quick]``.
"""

from __future__ import annotations

import sys

from cpjax.cli import main

if __name__ == "__main__":
    sys.exit(main(["reproduce", "scenario1", *sys.argv[1:]]))
