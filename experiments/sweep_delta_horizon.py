"""δ × H sweep on scenario 1: violation rate, infeasible-step rate and cost against δ,
one line per H (closed loop), plus the open loop (H = T) for reference.

    python experiments/sweep_delta_horizon.py [--quick] [--test-episodes N]

Cells are appended to results/sweeps/scenario1_delta_H.jsonl as they finish; rerunning
(after a kill, say) skips the cells already there. The plot and a markdown table are
rewritten from all cells at the end. Same as ``cpjax sweep``.
"""

from __future__ import annotations

import sys

from cpjax.cli import main

if __name__ == "__main__":
    sys.exit(main(["sweep", *sys.argv[1:]]))
