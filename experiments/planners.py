"""The planner comparison (see cpjax.studies.planners): the SQP, the CasADi + Ipopt
reference, the sampling MPC and the CBF filter on scenario 1's episodes, with paired
sign tests against the SQP.

    python experiments/planners.py            # 500 test episodes (the full scenario 1)
    python experiments/planners.py --quick    # the quick split, 100 test episodes

Writes results/planners/ (or results/planners_quick/): table.md, metrics.json,
config.toml and episodes/ (per-episode records). Data and checkpoints are cached in
cache/.
"""

import sys

from cpjax.cli import main

if __name__ == "__main__":  # the same as `cpjax reproduce planners [--quick ...]`
    sys.exit(main(["reproduce", "planners", *sys.argv[1:]]))
