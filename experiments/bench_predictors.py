"""Benchmark: accuracy and speed of the predictors on scenario-1 data.

* Data: the 4500 ORCA scenario-1 recordings (seed 0, cached), split 2000/2000/500.
* Accuracy: ADE and FDE on the 500 test recordings at mission time t = 0, predicting
  κ = 1..20 (2.5 s) from the 20 history samples and the current one, for constant
  velocity, the LSTM and the social LSTM (trained on the 2000 train recordings, 10 % of
  them held out for early stopping); also ADE averaged over every t = 0..19 (the cells the
  calibration uses), and a paired bootstrap of each LSTM's ADE minus constant velocity's
  over the test recordings.
* What an agent's own past holds (the plain LSTM's only input): simple rules that
  extrapolate it beyond constant velocity on scenario 1, and the plain LSTM trained on
  walkers that turn at constant rates (where the past does tell the future).
* Speed: the full calibration sweep (predictions, scores and the table) at K = 2000,
  T = 20, H = 20, N = 3 against calling the predictor once per t (the protocol's call
  with a traced t, and calls on histories sliced to t), interleaved in one run, with
  the LSTM core steps each must run.
* Training time to convergence (early stopping).

Writes results/bench/predictors.json; checkpoints go to cache/models/ (git-ignored).

    python experiments/bench_predictors.py [--epochs 30] [--repeats 5]
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.bench import time_interleaved
from cpjax.conformal import calibrate, quantile_index
from cpjax.conformal.scores import episode_scores
from cpjax.predictors import ConstantVelocity, displacement, metrics
from cpjax.predictors import checkpoint as ckpt
from cpjax.predictors.lstm import branch_schedule
from cpjax.predictors.train import TrainConfig, train
from cpjax.provenance import provenance, write_json
from cpjax.sim import WalkerConfig, random_walkers
from cpjax.studies.cache import StudyCache

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / "cache"


def ade_fde(predictor, test, t: int, H: int, per_recording: bool = False):
    """ADE/FDE (m) of predictions made at mission time t for κ = 1..H (all agents).

    With ``per_recording``, also the error sums and counts per recording (f64[K] each),
    from which a paired bootstrap resamples recordings.
    """
    a = test.t0 + t
    H = min(H, test.num_steps - 1 - a)
    f = jax.jit(jax.vmap(lambda p, v: predictor.predict(predictor.params, p, v, a, H)))
    pred = np.asarray(f(jnp.asarray(test.pos), jnp.asarray(test.valid)))
    err = displacement(pred, test.pos[:, a + 1 : a + 1 + H])  # [K, H, N]
    ok = test.valid[:, a + 1 : a + 1 + H] & test.valid[:, a][:, None]
    out = metrics.ade_fde(err, ok)
    if per_recording:
        sums = np.where(ok, err, 0.0).sum(axis=(1, 2), dtype=np.float64)
        return out + (sums, ok.sum(axis=(1, 2)).astype(np.float64))
    return out


def paired_bootstrap(a, b, n_boot: int = 4000, seed: int = 0):
    """95 % interval of ADE(a) - ADE(b) (m) over recordings resampled with replacement;
    ``a``, ``b``: (sums, counts) per recording of two predictors on the same recordings."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(a[0]), size=(n_boot, len(a[0])))
    d = a[0][idx].sum(1) / a[1][idx].sum(1) - b[0][idx].sum(1) / b[1][idx].sum(1)
    point = a[0].sum() / a[1].sum() - b[0].sum() / b[1].sum()
    lo, hi = np.quantile(d, [0.025, 0.975])
    return {"ade_minus_cv_m": float(point), "ci95_m": [float(lo), float(hi)], "n_boot": n_boot}


# walkers on circles (no heading noise): the check that the plain LSTM learns what an
# agent's own history holds, where scenario 1's history holds nearly nothing
TURNING = WalkerConfig(heading_noise=0.0, turn_rate=1.2, speed_range=(0.4, 1.2))


def own_history_rules(train_set, test, t: int, H: int) -> dict[str, float]:
    """ADE (m) at mission time t of simple rules that extrapolate an agent's own past
    beyond constant velocity, and of a ridge regression on its last 20 increments (in
    the frame of its current heading, fitted on ``train_set``): how much an agent's own
    history tells about its future in these data, the plain LSTM's only input."""
    a = test.t0 + t
    H = min(H, test.num_steps - 1 - a)
    k = np.arange(1, H + 1)[None, :, None, None]

    def err(d, pred):
        return float(np.linalg.norm(pred - d.pos[:, a + 1 : a + 1 + H], axis=-1).mean())

    def frame(d):
        p = d.pos.astype(np.float64)
        v = p[:, a] - p[:, a - 1]
        e1 = v / (np.linalg.norm(v, axis=-1, keepdims=True) + 1e-9)
        R = np.stack([e1, np.stack([-e1[..., 1], e1[..., 0]], -1)], -2)  # [K, N, 2, 2]
        inc = np.einsum("knij,ksnj->knsi", R, np.diff(p[:, a - 20 : a + 1], axis=1))
        X = inc.reshape(inc.shape[0] * inc.shape[1], -1)
        fut = p[:, a + 1 : a + 1 + H] - p[:, a][:, None] - k * v[:, None]  # minus CV
        Y = np.einsum("knij,khnj->knhi", R, fut).reshape(len(X), -1)
        return p, v, R, np.c_[X, np.ones(len(X))], Y

    p, v, R, X, _ = frame(test)
    dv = v - (p[:, a - 1] - p[:, a - 2])
    cv = p[:, a][:, None] + k * v[:, None]
    damp = 0.5 ** np.arange(1, H + 1)
    acc = cv + np.cumsum(np.cumsum(damp))[None, :, None, None] * dv[:, None]
    smooth = p[:, a][:, None] + k * (0.8 * v + 0.2 * (p[:, a] - p[:, a - 2]) / 2)[:, None]
    v_early = (p[:, 6] - p[:, 2]) / 4  # free walking before any encounter
    relax, q, vv = [], p[:, a].copy(), v.copy()
    for _ in range(H):
        vv = vv + 0.02 * (v_early - vv)
        q = q + vv
        relax.append(q)
    _, _, _, Xtr, Ytr = frame(train_set)
    W = np.linalg.solve(Xtr.T @ Xtr + 1e-2 * np.eye(Xtr.shape[1]), Xtr.T @ Ytr)
    corr = (X @ W).reshape(p.shape[0], p.shape[2], H, 2)
    ridge = cv + np.einsum("knji,knhj->khni", R, corr)  # back to world axes (R^T)
    return {
        "constant_velocity": err(test, cv),
        "damped_acceleration_0.5": err(test, acc),
        "velocity_smoothing_0.2": err(test, smooth),
        "relax_to_early_velocity_0.02": err(test, np.stack(relax, 1)),
        "ridge_on_20_increments": err(test, ridge),
    }


def per_t_table(predictor, cal, delta, T, H, sliced=False):
    """Baseline: one jitted predictor call per mission step t (re-encoding the past).

    ``sliced=False``: the protocol's call, ``predict`` with a traced t on the whole
    recording (one compiled function; the LSTM's encoder runs over all S steps and
    freezes its state after t). ``sliced=True``: each call sees only the history
    ``pos[: t0 + t + 1]`` (one compiled function per t), so the encoder runs t0 + t + 1
    steps, the least re-encoding a per-t call can do.
    """
    K = cal.num_recordings
    t0, S = cal.t0, cal.num_steps
    p = quantile_index(K, delta / T)
    pos, valid = jnp.asarray(cal.pos), jnp.asarray(cal.valid)
    pad = max(0, t0 + T + H - S)
    pos_p = jnp.pad(pos, ((0, 0), (0, pad), (0, 0), (0, 0)))
    valid_p = jnp.pad(valid, ((0, 0), (0, pad), (0, 0)))

    def one_t(pos, valid, pos_p, valid_p, t, a=None):
        if a is not None:  # static history length a = t0 + t + 1
            pos, valid = pos[:, :a], valid[:, :a]
        pr = jax.vmap(lambda q, v: predictor.predict(predictor.params, q, v, t0 + t, H))(
            pos, valid
        )  # [K, H, N, 2]
        # score the κ column of this t with the same kernel (a one-row sweep at t0 + t)
        sl = jax.vmap(lambda q: jax.lax.dynamic_slice_in_dim(q, t, q.shape[0] - T + 1, 0))
        R = jax.vmap(lambda pr_, q, v: episode_scores(pr_[None], q, v, t0))(
            pr, sl(pos_p), sl(valid_p)
        )
        return R[:, 0]  # [K, H]

    if sliced:
        rows = []
        for t in range(T):
            f = predictor.jitted(
                ("per_t_sliced", t0, T, H, t),
                lambda t=t: jax.jit(functools.partial(one_t, t=t, a=t0 + t + 1)),
            )
            rows.append(np.asarray(f(pos, valid, pos_p, valid_p)))
    else:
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
    data, gen = StudyCache(CACHE).orca(4500, args.seed)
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
    per_rec = {}
    for name, pr in predictors.items():
        ade0, fde0, *per_rec[name] = ade_fde(pr, test, 0, H, per_recording=True)
        ades = [ade0] + [ade_fde(pr, test, t, H)[0] for t in range(4, T, 4)]
        accuracy[name] = {"ade_t0": ade0, "fde_t0": fde0, "ade_mean_over_t": float(np.mean(ades))}
        if name != "constant_velocity":
            accuracy[name]["vs_cv_t0"] = paired_bootstrap(
                per_rec[name], per_rec["constant_velocity"], seed=args.seed
            )
        print(
            f"{name:18s} ADE {ade0:.4f} m  FDE {fde0:.4f} m  (mean ADE over t {np.mean(ades):.4f})"
        )

    # does the plain LSTM learn what an agent's own past holds? (scenario 1 holds little)
    walk = random_walkers(1500, args.seed, TURNING)
    w_train, w_test = walk.split([1000, 500], seed=args.seed)
    c0 = time.perf_counter()
    w_lstm, w_log = train(w_train, "lstm", config=TrainConfig(epochs=8, seed=args.seed))
    learn = {
        "data": f"random_walkers(1500, {TURNING}): 1000 train / 500 test",
        "train_epochs": 8,
        "train_wall_s": time.perf_counter() - c0,
        "ade_t0_m": {
            "constant_velocity": ade_fde(ConstantVelocity(), w_test, 0, H)[0],
            "lstm": ade_fde(w_lstm, w_test, 0, H)[0],
        },
    }
    print(f"turning walkers: ADE {learn['ade_t0_m']}")
    rules = own_history_rules(train_set, test, 0, H)
    print(f"own-history rules on scenario 1, ADE at t = 0: {rules}")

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
        ref_sliced = per_t_table(pr, cal, delta, T, H, sliced=True)  # compiles 20 calls
        diff = max(diff, float(np.abs(ref_sliced[d] - ref[d]).max()))
        timed = time_interleaved(
            {
                "sweep": lambda pr=pr: calibrate(pr, cal, delta, T, H),
                "per_t": lambda pr=pr: per_t_table(pr, cal, delta, T, H),
                "per_t_sliced": lambda pr=pr: per_t_table(pr, cal, delta, T, H, sliced=True),
            },
            args.repeats,
        )
        sched = branch_schedule(T, H, cal.t0, cal.num_steps)
        S = cal.num_steps
        speed[name] = {
            "sweep": {**timed["sweep"], "first_call_s": first},
            "per_t_calls": {**timed["per_t"], "first_call_s": first_base},
            "per_t_calls_history_sliced": timed["per_t_sliced"],
            "speedup": timed["per_t"]["median_s"] / timed["sweep"]["median_s"],
            "speedup_vs_history_sliced": timed["per_t_sliced"]["median_s"]
            / timed["sweep"]["median_s"],
            # LSTM core steps per recording and agent: the work each variant must do
            "core_steps_per_agent": {
                "sweep": cal.t0 + T + sched.width * sched.rows,
                "per_t_calls": T * (S + H - 1),
                "per_t_calls_history_sliced": sum(cal.t0 + t + 1 for t in range(T)) + T * (H - 1),
            },
            "max_abs_table_diff": diff,
            "defined_cells": int(d.sum()),
        }
        print(
            f"{name}: sweep {timed['sweep']['median_s']:.2f} s, per-t "
            f"{timed['per_t']['median_s']:.2f} s ({speed[name]['speedup']:.1f}x), "
            f"per-t on sliced histories {timed['per_t_sliced']['median_s']:.2f} s "
            f"({speed[name]['speedup_vs_history_sliced']:.1f}x), table diff {diff:.2e}"
        )

    out = {
        "benchmark": "predictors on scenario-1 data: accuracy, calibration-sweep speed, training",
        "data": {"generator": data.meta["generator"], "split": [2000, 2000, 500], **gen},
        "sizes": {"K": cal.num_recordings, "T": T, "H": H, "N": cal.num_agents},
        "note_defined_cells": (
            "recordings hold 20 history + 21 mission samples, so C[t, κ] is defined for "
            "t + κ <= 20 (210 of 400 cells); the LSTM sweep packs only the needed rollout "
            "steps (branch_schedule), the per-t baselines compute all H steps"
        ),
        "accuracy_m": accuracy,
        "own_history_learnability": learn,
        "own_history_rules_ade_t0_m": rules,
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
