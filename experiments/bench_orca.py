"""Benchmark: ORCA scenario-1 generation, batched against the per-episode call.

Measures recordings per second of ``generate_circle_crossing`` (scenes simulated in
lock-step batches, one compiled program) against the same jitted simulator called once
per scene, on the same scenes, in one run. Writes results/bench/orca.json.

    python experiments/bench_orca.py [--num 4500] [--serial 150]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.provenance import provenance, write_json
from cpjax.sim.circle_crossing import (
    CircleCrossingConfig,
    episode_simulator,
    generate_circle_crossing,
    sample_scene,
)

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num", type=int, default=4500, help="recordings, batched run")
    ap.add_argument("--serial", type=int, default=150, help="scenes timed one by one")
    ap.add_argument("--batch-size", type=int, default=512)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "results/bench/orca.json"))
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    cfg = CircleCrossingConfig()

    # compile both programs first: a small generation with the same slot count, and
    # one single scene
    c0 = time.perf_counter()
    generate_circle_crossing(16, args.seed + 1, cfg, batch_size=args.batch_size)
    compile_batch = time.perf_counter() - c0
    rng = np.random.default_rng(args.seed + 1)
    s, g = sample_scene(rng, cfg)
    one = episode_simulator(cfg)
    c0 = time.perf_counter()
    jax.block_until_ready(one(jnp.asarray(s, jnp.float32), jnp.asarray(g, jnp.float32)))
    compile_single = time.perf_counter() - c0

    # batched: the whole generator, host-side sampling and filtering included
    b0 = time.perf_counter()
    traj, report = generate_circle_crossing(args.num, args.seed, cfg, batch_size=args.batch_size)
    batched_s = time.perf_counter() - b0

    # serial: the same jitted simulator, one scene per call
    rng = np.random.default_rng(args.seed)
    s0 = time.perf_counter()
    for _ in range(args.serial):
        s, g = sample_scene(rng, cfg)
        jax.block_until_ready(one(jnp.asarray(s, jnp.float32), jnp.asarray(g, jnp.float32)))
    serial_s = time.perf_counter() - s0

    batched_rate = report.simulated / batched_s
    serial_rate = args.serial / serial_s
    out = {
        "benchmark": "ORCA circle-crossing generation, batched vs per-episode",
        "config": cfg.to_dict(),
        "batched": {
            "recordings_kept": report.accepted,
            "scenes_simulated": report.simulated,
            "wall_s": batched_s,
            "recordings_per_s": batched_rate,
            "batch_size": args.batch_size,
            "warmup_s": compile_batch,
            "warmup_note": "compile + a 16-recording run with the same slot count",
        },
        "serial": {
            "scenes": args.serial,
            "wall_s": serial_s,
            "recordings_per_s": serial_rate,
            "compile_s": compile_single,
            "projected_s_for_num": args.num / serial_rate,
        },
        "speedup": batched_rate / serial_rate,
        "target": "4500 recordings in under 120 s",
        "target_met": bool(report.accepted >= 4500 and batched_s < 120)
        if args.num >= 4500
        else None,
        "generation_report": report.to_dict(),
        "provenance": provenance(vars(args), args.seed, time.perf_counter() - t_start),
    }
    write_json(args.out, out)
    print(
        f"batched: {report.accepted} recordings in {batched_s:.1f} s "
        f"({batched_rate:.0f}/s, compile {compile_batch:.1f} s apart); serial: "
        f"{serial_rate:.1f}/s -> speedup {out['speedup']:.1f}x; wrote {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
