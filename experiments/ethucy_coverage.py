"""Real pedestrians: ETH/UCY prediction accuracy and conformal coverage of C_{τ|0}.

For each leave-one-out benchmark (eth, hotel, univ, zara1, zara2): windows of 8 observed
+ 12 predicted samples (0.4 s) around each focal pedestrian with its 2 nearest
neighbours; the LSTM and the social LSTM trained on the benchmark's train scenes (early
stopping on its val scenes); ADE/FDE of the focal pedestrian (8 -> 12) against constant
velocity; and the empirical joint coverage of the regions C_{τ|0}, τ = 1..12, at
δ = 0.05 (δ̄ = δ/12, Theorem 1) in two settings:

* exchangeable: calibrate and test on random disjoint halves of the held-out scene's
  windows (repeated over seeded halves);
* shifted: calibrate on the train scenes' windows, test on the held-out scene.

Writes results/ethucy/{coverage.json, table.md, radius_vs_horizon.png}.

    python experiments/ethucy_coverage.py --data PATH_TO_ETHUCY [--epochs 4]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from cpjax.conformal import (
    calibration_scores,
    coverage_from_scores,
    min_calibration_size,
    table_from_scores,
)
from cpjax.data import split_indices
from cpjax.data.ethucy import BENCHMARKS, load_benchmark
from cpjax.io import atomic_write_text, save_figure
from cpjax.predictors import ConstantVelocity, ade_fde, displacement
from cpjax.predictors import checkpoint as ckpt
from cpjax.predictors.train import TrainConfig, train
from cpjax.provenance import provenance, write_json

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / "cache"

OBS, PRED = 8, 12


def focal_ade_fde(pred, data):
    a = data.t0
    f = jax.jit(jax.vmap(lambda p, v: pred.predict(pred.params, p, v, a, PRED)))
    out = np.asarray(f(jnp.asarray(data.pos), jnp.asarray(data.valid)))[:, :, 0]
    return ade_fde(displacement(out, data.pos[:, a + 1 :, 0]))  # focal is present


def subsample(traj, n, seed):
    if len(traj) <= n:
        return traj
    return traj.subset(split_indices(len(traj), [n], seed=seed)[0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="the ETH/UCY folder (with splits.json)")
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--max-train", type=int, default=3000, help="train windows per model")
    ap.add_argument("--reps", type=int, default=20, help="exchangeable half splits")
    ap.add_argument("--delta", type=float, default=0.05)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--benchmarks", default=",".join(BENCHMARKS))
    ap.add_argument("--out", default=str(ROOT / "results/ethucy"))
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    delta, T = args.delta, PRED
    results, curves = {}, {}
    for bench in args.benchmarks.split(","):
        kw = dict(obs=OBS, pred=PRED, num_agents=3)
        tr = subsample(
            load_benchmark(args.data, bench, "train", stride=2, **kw), args.max_train, args.seed
        )
        va = subsample(load_benchmark(args.data, bench, "val", stride=2, **kw), 600, args.seed)
        te = load_benchmark(args.data, bench, "test", stride=1, **kw)
        preds = {"constant_velocity": ConstantVelocity()}
        train_info = {}
        for model in ("lstm", "social_lstm"):
            d = CACHE / "models" / f"ethucy_{bench}_{model}_e{args.epochs}_s{args.seed}"
            if d.exists():
                preds[model] = ckpt.load(d)
                train_info[model] = preds[model].checkpoint_meta["extra"]
            else:
                cfg = TrainConfig(epochs=args.epochs, seed=args.seed, patience=3)
                p, log = train(tr, model, config=cfg, val=va)
                ckpt.save(p, d, {"train_log": log.to_dict()})
                preds[model], train_info[model] = p, {"train_log": log.to_dict()}
        r = {"windows": {"train": len(tr), "val": len(va), "test": len(te)}, "models": {}}
        for name, p in preds.items():
            ade, fde = focal_ade_fde(p, te)
            R_te = np.asarray(calibration_scores(p, te, T, T)[0], np.float64)
            R_tr = np.asarray(calibration_scores(p, tr, T, T)[0], np.float64)
            defined = np.zeros((T, T), bool)
            defined[0] = True  # only the regions C_{τ|0}
            # (ii) shifted: calibrate on the train scenes, test on the held-out scene
            shifted_tab = table_from_scores(R_tr, delta, T, defined=defined)
            shifted = coverage_from_scores(shifted_tab, R_te).joint_t0
            # (i) exchangeable: random halves of the held-out scene
            ex_rates, ex_C = [], []
            K_half = len(te) // 2
            for rep in range(args.reps):
                i_cal, i_te = split_indices(len(te), [0.5, 0.5], seed=args.seed + rep)
                # a half smaller than min_calibration_size gives infinite regions (ETH);
                # the table reports them (coverage trivially 1), so continue, loudly
                tab = table_from_scores(R_te[i_cal], delta, T, defined=defined, on_infinite="warn")
                ex_rates.append(coverage_from_scores(tab, R_te[i_te]).joint_t0)
                ex_C.append(tab.C[0])
            cov = np.array([e.rate for e in ex_rates])
            first = ex_rates[0]
            r["models"][name] = {
                "ade_m": ade,
                "fde_m": fde,
                "exchangeable": {
                    "coverage_mean": float(cov.mean()),
                    "coverage_sem": float(cov.std(ddof=1) / np.sqrt(len(cov))),
                    "first_split": first.to_dict(),
                    "guaranteed": 1 - delta,
                    "K_cal": int(K_half),
                    "finite_regions": bool(np.isfinite(np.mean(ex_C, 0)).all()),
                },
                "shifted": {
                    **shifted.to_dict(),
                    "K_cal": len(tr),
                    "finite_regions": bool(np.isfinite(shifted_tab.C[0]).all()),
                },
                "C_t0_exchangeable_mean": np.mean(ex_C, 0).tolist(),
                "C_t0_shifted": shifted_tab.C[0].tolist(),
            }
            curves[(bench, name)] = (np.mean(ex_C, 0), shifted_tab.C[0])
            print(
                f"{bench:5s} {name:18s} ADE {ade:.3f} FDE {fde:.3f} | exch {cov.mean():.3f} "
                f"| shifted {shifted.rate:.3f} {tuple(round(x, 3) for x in shifted.interval)}",
                flush=True,
            )
        r["training"] = train_info
        results[bench] = r

    write_json(
        out / "coverage.json",
        {
            "experiment": "ethucy_coverage",
            "obs": OBS,
            "pred": PRED,
            "delta": delta,
            "num_agents": 3,
            "results": results,
            "provenance": provenance(
                {k: v for k, v in vars(args).items() if k != "data"},
                args.seed,
                time.perf_counter() - t_start,
            ),
        },
    )
    benches = list(results)
    fig, axes = plt.subplots(1, len(benches), figsize=(4 * len(benches), 3.6), sharey=True)
    axes = np.atleast_1d(axes)
    tau = np.arange(1, T + 1)
    for ax, b in zip(axes, benches, strict=True):
        for name, c in (("constant_velocity", "k"), ("lstm", "b"), ("social_lstm", "r")):
            ex, sh = curves[(b, name)]
            ax.plot(tau, ex, c + "-", label=f"{name} (exch.)")
            ax.plot(tau, sh, c + ":", label=f"{name} (shifted)")
        ax.set(title=b, xlabel="τ (0.4 s steps)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("C_{τ|0} (m), δ = 0.05")
    axes[-1].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, out / "radius_vs_horizon.png", dpi=80)

    kmin = min_calibration_size(delta, T)
    lines = [
        "# ETH/UCY: accuracy and coverage of the C_{τ|0} regions",
        "",
        f"8 observed -> 12 predicted samples (0.4 s), focal pedestrian + 2 nearest "
        f"neighbours, δ = {delta} over τ = 1..12 (δ̄ = δ/12). LSTMs trained "
        f"{args.epochs} epochs on ≤ {args.max_train} train windows. Guaranteed joint "
        f"coverage {1 - delta:.2f}.",
        "",
        "| benchmark | predictor | ADE (m) | FDE (m) | exchangeable coverage (mean ± s.e.) "
        "| shifted coverage [95 % CI] |",
        "|---|---|---|---|---|---|",
    ]
    for b, r in results.items():
        for name, m in r["models"].items():
            ex, sh = m["exchangeable"], m["shifted"]
            inf = "" if ex["finite_regions"] else f" (C = ∞: K = {ex['K_cal']} < {kmin})"
            lines.append(
                f"| {b} | {name} | {m['ade_m']:.3f} | {m['fde_m']:.3f} | "
                f"{ex['coverage_mean']:.3f} ± {ex['coverage_sem']:.3f}{inf} | "
                f"{sh['rate']:.3f} [{sh['ci95'][0]:.3f}, {sh['ci95'][1]:.3f}] |"
            )
    lines += [
        "",
        f"Finite regions need K ≥ {kmin} calibration windows at δ = {delta}, T = 12 "
        "(Lemma 1): a held-out half smaller than that gives C = ∞ and trivial coverage, "
        "marked in the table.",
        "",
        "Shifted coverage may fall short: the held-out scene is a different place "
        "with different crowds, so its scores are not exchangeable with the train "
        "scenes' (Lemma 1's assumption).",
        "",
        f"Written by `experiments/ethucy_coverage.py` in {time.perf_counter() - t_start:.0f} s.",
        "",
    ]
    atomic_write_text(out / "table.md", "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
