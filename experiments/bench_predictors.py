"""Benchmark: accuracy and speed of the predictors on scenario-1 data.

* Data: the 4500 ORCA scenario-1 recordings (seed 0, cached), split 2000/2000/500.
* Accuracy: ADE and FDE on the 500 test recordings at mission time t = 0, predicting
  κ = 1..20 (2.5 s) from the 20 history samples and the current one, for constant
  velocity, the LSTM and the social LSTM (trained on the 2000 train recordings, 10 % of
  them held out for early stopping); also ADE averaged over every t = 0..19 (the cells the
  calibration uses).
* Speed: the full calibration sweep (predictions, scores and the table) at K = 2000,
  T = 20, H = 20, N = 3 against calling the predictor once per t, in one run.
* Training time to convergence (early stopping).

Writes results/bench/predictors.json; checkpoints go to cache/models/ (git-ignored).

    python experiments/bench_predictors.py [--epochs 30] [--repeats 5]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import CACHE, ROOT, cached_orca, time_interleaved  # noqa: E402

from cpjax.conformal import calibrate, quantile_index  # noqa: E402
from cpjax.conformal.scores import episode_scores  # noqa: E402
from cpjax.predictors import ConstantVelocity  # noqa: E402
from cpjax.predictors import checkpoint as ckpt  # noqa: E402
from cpjax.predictors.train import TrainConfig, train  # noqa: E402
from cpjax.provenance import provenance, write_json  # noqa: E402


def ade_fde(predictor, test, t: int, H: int):
    """ADE/FDE (m) of predictions made at mission time t for κ = 1..H (all agents)."""
    a = test.t0 + t
    H = min(H, test.num_steps - 1 - a)
    f = jax.jit(jax.vmap(lambda p, v: predictor.predict(predictor.params, p, v, a, H)))
    pred = np.asarray(f(jnp.asarray(test.pos), jnp.asarray(test.valid)))
    err = np.linalg.norm(pred - test.pos[:, a + 1 : a + 1 + H], axis=-1)  # [K, H, N]
    ok = test.valid[:, a + 1 : a + 1 + H] & test.valid[:, a][:, None]
    return float(err[ok].mean()), float(err[:, -1][ok[:, -1]].mean())


def per_t_table(predictor, cal, delta, T, H):
    """Baseline: one jitted predictor call per mission step t (re-encoding the past)."""
    K = cal.num_recordings
    t0, S = cal.t0, cal.num_steps
    p = quantile_index(K, delta / T)
    pos, valid = jnp.asarray(cal.pos), jnp.asarray(cal.valid)
    pad = max(0, t0 + T + H - S)
    pos_p = jnp.pad(pos, ((0, 0), (0, pad), (0, 0), (0, 0)))
    valid_p = jnp.pad(valid, ((0, 0), (0, pad), (0, 0)))

    def one_t(pos, valid, pos_p, valid_p, t):
        pr = jax.vmap(lambda q, v: predictor.predict(predictor.params, q, v, t0 + t, H))(
            pos, valid
        )  # [K, H, N, 2]
        # score the κ column of this t with the same kernel (a one-row sweep at t0 + t)
        sl = jax.vmap(lambda q: jax.lax.dynamic_slice_in_dim(q, t, q.shape[0] - T + 1, 0))
        R = jax.vmap(lambda pr_, q, v: episode_scores(pr_[None], q, v, t0))(
            pr, sl(pos_p), sl(valid_p)
        )
        return R[:, 0]  # [K, H]

    f = predictor.jitted(("per_t_baseline", t0, T, H), lambda: jax.jit(one_t))
    rows = [np.asarray(f(pos, valid, pos_p, valid_p, t)) for t in range(T)]
    R = np.stack(rows, 1)  # [K, T, H]
    C = np.sort(R, axis=0)[p - 1]
    t_idx = np.arange(T)[:, None]
    k_idx = np.arange(1, H + 1)[None]
    return np.where(t0 + t_idx + k_idx <= S - 1, C, np.nan)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--retrain", action="store_true", help="ignore cached checkpoints")
    ap.add_argument("--out", default=str(ROOT / "results/bench/predictors.json"))
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    data, gen = cached_orca(4500, args.seed)
    train_set, cal, test = data.split([2000, 2000, 500], seed=args.seed)
    delta, T, H = 0.05, 20, 20

    predictors = {"constant_velocity": ConstantVelocity()}
    training = {}
    for model in ("lstm", "social_lstm"):
        d = CACHE / "models" / f"{model}_s{args.seed}_e{args.epochs}"
        if d.exists() and not args.retrain:
            pr = ckpt.load(d)
            training[model] = {**pr.checkpoint_meta["extra"]["train_log"], "cached": True}
        else:
            tcfg = TrainConfig(epochs=args.epochs, seed=args.seed)
            pr, log = train(train_set, model, config=tcfg, progress=True)
            ckpt.save(pr, d, {"train_log": log.to_dict(), "train_config": tcfg.to_dict()})
            training[model] = {**log.to_dict(), "cached": False}
        predictors[model] = pr

    accuracy = {}
    for name, pr in predictors.items():
        ade0, fde0 = ade_fde(pr, test, 0, H)
        ades = [ade_fde(pr, test, t, H)[0] for t in range(0, T, 4)]
        accuracy[name] = {"ade_t0": ade0, "fde_t0": fde0, "ade_mean_over_t": float(np.mean(ades))}
        print(
            f"{name:18s} ADE {ade0:.4f} m  FDE {fde0:.4f} m  (mean ADE over t {np.mean(ades):.4f})"
        )

    speed = {}
    for name in ("lstm", "social_lstm"):
        pr = predictors[name]
        c0 = time.perf_counter()
        table = calibrate(pr, cal, delta, T, H)
        first = time.perf_counter() - c0
        c0 = time.perf_counter()
        ref = per_t_table(pr, cal, delta, T, H)
        first_base = time.perf_counter() - c0
        d = table.defined
        diff = float(np.abs(table.C[d] - ref[d]).max())
        timed = time_interleaved(
            {
                "sweep": lambda pr=pr: calibrate(pr, cal, delta, T, H),
                "per_t": lambda pr=pr: per_t_table(pr, cal, delta, T, H),
            },
            args.repeats,
        )
        speed[name] = {
            "sweep": {**timed["sweep"], "first_call_s": first},
            "per_t_calls": {**timed["per_t"], "first_call_s": first_base},
            "speedup": timed["per_t"]["median_s"] / timed["sweep"]["median_s"],
            "max_abs_table_diff": diff,
            "defined_cells": int(d.sum()),
        }
        print(
            f"{name}: sweep {timed['sweep']['median_s']:.2f} s, per-t "
            f"{timed['per_t']['median_s']:.2f} s ({speed[name]['speedup']:.1f}x), "
            f"table diff {diff:.2e}"
        )

    out = {
        "benchmark": "predictors on scenario-1 data: accuracy, calibration-sweep speed, training",
        "data": {"generator": data.meta["generator"], "split": [2000, 2000, 500], **gen},
        "sizes": {"K": cal.num_recordings, "T": T, "H": H, "N": cal.num_agents},
        "note_defined_cells": (
            "recordings hold 20 history + 21 mission samples, so C[t, κ] is defined for "
            "t + κ <= 20 (210 of 400 cells); the LSTM sweep skips the undefined rollout "
            "steps, the per-t baseline computes all H steps"
        ),
        "accuracy_m": accuracy,
        "calibration_speed": speed,
        "training": training,
        "targets": {
            "lstms_beat_cv_on_ade": all(
                accuracy[m]["ade_t0"] < accuracy["constant_velocity"]["ade_t0"]
                for m in ("lstm", "social_lstm")
            ),
            "lstm_sweep_le_3s": speed["lstm"]["sweep"]["median_s"] <= 3.0,
            "lstm_speedup_ge_5x": speed["lstm"]["speedup"] >= 5.0,
        },
        "provenance": provenance(vars(args), args.seed, time.perf_counter() - t_start),
    }
    out["data"].pop("goal_time", None)
    out["data"].pop("min_dist", None)
    write_json(args.out, out)
    print(f"targets: {out['targets']}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
