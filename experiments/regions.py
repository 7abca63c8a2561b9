"""Regions beyond the union bound on scenario-1 data, and ACI under a distribution shift
(see cpjax.studies.regions).

    python experiments/regions.py                          # the full run (< 1 minute)
    python experiments/regions.py --data PATH_TO_ETHUCY    # with ETH/UCY's shifted setting

Writes results/regions/: table.md, metrics.json, regions.json, config.toml,
radius_vs_horizon.png, aci.png. The same as ``cpjax reproduce regions [--quick]``.
"""

from __future__ import annotations

import sys

from cpjax.cli import main

if __name__ == "__main__":
    sys.exit(main(["reproduce", "regions", *sys.argv[1:]]))
