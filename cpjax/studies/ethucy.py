"""The ETH/UCY study: prediction accuracy and conformal coverage of the regions C_{τ|0}
on real pedestrians (:class:`~cpjax.studies.config.EthucyConfig`).

For each leave-one-out benchmark (eth, hotel, univ, zara1, zara2): windows of ``obs``
observed + ``pred`` predicted samples (Δ = 0.4 s) around each focal pedestrian with its
nearest neighbours (``agents`` in all); the LSTM and the social LSTM trained on the
benchmark's train scenes (early stopping on its val scenes; checkpoints in the study
cache, keyed by their training data, so a rerun reads them back); ADE/FDE of the focal
pedestrian against constant velocity; and the empirical joint coverage of the regions
C_{τ|0}, τ = 1..pred, at δ (δ̄ = δ/pred, Theorem 1) in two settings:

* exchangeable: calibrate and test on random disjoint halves of the held-out scene's
  windows (repeated over ``reps`` seeded halves);
* shifted: calibrate on the train scenes' windows, test on the held-out scene.

No robot is planned: ``metrics.json`` has no episode cells; its numbers are its fields
(``results``: per benchmark, its windows, each predictor's accuracy and coverage, the
training logs), a region map of C_{τ|0} per benchmark, ``table.md`` and the figure
``radius_vs_horizon.png``. ``coverage.json`` keeps the layout
``experiments/ethucy_coverage.py`` wrote.

    cpjax reproduce ethucy --data PATH_TO_ETHUCY [--quick]
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from cpjax.conformal import (
    calibration_scores,
    coverage_from_scores,
    min_calibration_size,
    table_from_scores,
)
from cpjax.data import Trajectories, split_indices, subsample
from cpjax.predictors.base import Predictor
from cpjax.predictors.config import TrainConfig
from cpjax.predictors.metrics import focal_ade_fde
from cpjax.studies.base import Context, Prepared, Report, Study
from cpjax.studies.cache import PredictorSpec
from cpjax.studies.config import EthucyConfig

__all__ = [
    "PREDICTORS",
    "Benchmark",
    "EthucyConfig",
    "EthucyData",
    "EthucyResults",
    "EthucyStudy",
    "focal_ade_fde",
]

TITLE = "ETH/UCY: accuracy and coverage of the C_{τ|0} regions"
#: the predictors' names in the result files, by the config's name of them ("cv":
#: constant velocity, nothing to train)
PREDICTORS = {"cv": "constant_velocity", "lstm": "lstm", "social_lstm": "social_lstm"}


@dataclasses.dataclass(frozen=True)
class Benchmark:
    """One leave-one-out benchmark's windows: ``train`` (its train scenes, at most
    ``max_train``), ``val`` (its val scenes, at most ``max_val``) and ``test`` (the
    held-out scene), each ``pos f32[K, obs + pred, agents, 2]`` with t0 = obs − 1 and the
    focal pedestrian at agent 0."""

    train: Trajectories
    val: Trajectories
    test: Trajectories


@dataclasses.dataclass(frozen=True)
class EthucyData:
    """The benchmarks' windows, benchmark name → :class:`Benchmark`, in the config's
    order."""

    benchmarks: dict[str, Benchmark]


@dataclasses.dataclass(frozen=True)
class EthucyResults:
    """What the study computed.

    Attributes:
      results: benchmark → its ``windows`` (train, val, test counts), ``models``
        (predictor → ADE/FDE, exchangeable and shifted coverage, their C_{τ|0}) and
        ``training`` (the LSTMs' training logs), the layout of ``coverage.json``.
      curves: benchmark → predictor → (the exchangeable halves' mean C_{τ|0} f64[pred],
        the shifted C_{τ|0} f64[pred]), the figure's lines.
    """

    results: dict[str, dict[str, Any]]
    curves: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]


@dataclasses.dataclass(frozen=True)
class EthucyStudy(
    Study[EthucyConfig, EthucyData, dict[str, dict[str, Predictor]], None, EthucyResults]
):
    """The ETH/UCY study: per benchmark, three predictors' accuracy and the coverage of
    their regions C_{τ|0}, exchangeable and shifted."""

    config: EthucyConfig = EthucyConfig()
    name = "ethucy"

    @property
    def seed(self) -> int:
        return self.config.seed

    def data(self, ctx: Context) -> EthucyData:
        """Every benchmark's train, val and test windows, read from the ETH/UCY folder."""
        from cpjax.data.ethucy import load_benchmark

        cfg = self.config
        if not cfg.data:
            raise ValueError(
                "the ETH/UCY study reads the ETH/UCY folder: pass --data PATH (the folder "
                "with splits.json, as `cpjax data ethucy` writes it) or set data in the "
                "config file."
            )
        if not (Path(cfg.data) / "splits.json").exists():
            raise FileNotFoundError(
                f"EthucyConfig.data = {cfg.data!r} has no splits.json; pass the ETH/UCY "
                "folder (`cpjax data ethucy` writes one)."
            )
        kw = {"obs": cfg.obs, "pred": cfg.pred, "num_agents": cfg.agents}
        out = {}
        for b in cfg.benchmarks:
            tr = load_benchmark(cfg.data, b, "train", stride=cfg.train_stride, **kw)
            va = load_benchmark(cfg.data, b, "val", stride=cfg.train_stride, **kw)
            te = load_benchmark(cfg.data, b, "test", stride=cfg.test_stride, **kw)
            out[b] = Benchmark(
                subsample(tr, cfg.max_train, cfg.seed), subsample(va, cfg.max_val, cfg.seed), te
            )
        return EthucyData(out)

    def predictor_spec(self, benchmark: str = "", model: str = "cv") -> PredictorSpec:
        """The ``model`` of ``benchmark``: trained ``epochs`` with early stopping on its
        val windows (patience ``patience``), cached as ``ethucy_<benchmark>_<model>``."""
        cfg = self.config
        return PredictorSpec(
            model=model,
            train=TrainConfig(epochs=cfg.epochs, seed=cfg.seed, patience=cfg.patience),
            tag=f"ethucy_{benchmark}_{model}",
            identity=(benchmark, cfg.obs, cfg.pred, cfg.agents),
        )

    def predictor(
        self, data: EthucyData, ctx: Context
    ) -> tuple[dict[str, dict[str, Predictor]], dict[str, dict[str, Any]]]:
        """Every benchmark's predictors (the config's, named as :data:`PREDICTORS` names
        them), the LSTMs trained on its train windows (early stopping on its val windows)
        or read from the cache. Returns (benchmark → name → predictor, benchmark → name →
        its info)."""
        preds: dict[str, dict[str, Predictor]] = {}
        info: dict[str, dict[str, Any]] = {}
        for b, bench in data.benchmarks.items():
            preds[b], info[b] = {}, {}
            for model in self.config.predictors:
                name = PREDICTORS[model]
                spec = self.predictor_spec(b, model)
                preds[b][name], info[b][name] = ctx.cache.predictor(
                    spec, bench.train, ctx.progress, val=bench.val
                )
        return preds, info

    def calibrate(self, predictor: Any, data: EthucyData) -> None:
        """None: each benchmark and predictor calibrates its own tables (``episodes``)."""
        return None

    def episodes(self, prep: Prepared, ctx: Context) -> EthucyResults:
        results, curves = {}, {}
        for b, bench in prep.data.benchmarks.items():
            with ctx.lap(b):
                results[b], curves[b] = self._benchmark(
                    b, bench, prep.predictor[b], prep.predictor_info[b], ctx
                )
        return EthucyResults(results, curves)

    def _benchmark(
        self,
        b: str,
        bench: Benchmark,
        preds: dict[str, Predictor],
        info: dict[str, dict[str, Any]],
        ctx: Context,
    ) -> tuple[dict[str, Any], dict[str, tuple[np.ndarray, np.ndarray]]]:
        """One benchmark's row of ``results`` and its figure's curves."""
        cfg = self.config
        delta, T, tr, te = cfg.delta, cfg.pred, bench.train, bench.test
        windows = {"train": len(tr), "val": len(bench.val), "test": len(te)}
        r: dict[str, Any] = {"windows": windows, "models": {}}
        curves = {}
        defined = np.zeros((T, T), bool)
        defined[0] = True  # only the regions C_{τ|0}
        for name, p in preds.items():
            ade, fde = focal_ade_fde(p, te, T)
            R_te = np.asarray(calibration_scores(p, te, T, T)[0], np.float64)
            R_tr = np.asarray(calibration_scores(p, tr, T, T)[0], np.float64)
            # (ii) shifted: calibrate on the train scenes, test on the held-out scene
            shifted_tab = table_from_scores(R_tr, delta, T, defined=defined)
            shifted = coverage_from_scores(shifted_tab, R_te).joint_t0
            # (i) exchangeable: random halves of the held-out scene
            ex_rates, ex_C = [], []
            for rep in range(cfg.reps):
                i_cal, i_te = split_indices(len(te), [0.5, 0.5], seed=cfg.seed + rep)
                # a half smaller than min_calibration_size gives infinite regions (ETH);
                # the table reports them (coverage trivially 1), so continue, loudly
                tab = table_from_scores(R_te[i_cal], delta, T, defined=defined, on_infinite="warn")
                ex_rates.append(coverage_from_scores(tab, R_te[i_te]).joint_t0)
                ex_C.append(tab.C[0])
            cov = np.array([e.rate for e in ex_rates])
            ex_mean = np.mean(ex_C, 0)
            r["models"][name] = {
                "ade_m": ade,
                "fde_m": fde,
                "exchangeable": {
                    "coverage_mean": float(cov.mean()),
                    "coverage_sem": float(cov.std(ddof=1) / np.sqrt(len(cov))),
                    "first_split": ex_rates[0].to_dict(),
                    "guaranteed": 1 - delta,
                    "K_cal": int(len(te) // 2),
                    "finite_regions": bool(np.isfinite(ex_mean).all()),
                },
                "shifted": {
                    **shifted.to_dict(),
                    "K_cal": len(tr),
                    "finite_regions": bool(np.isfinite(shifted_tab.C[0]).all()),
                },
                "C_t0_exchangeable_mean": ex_mean.tolist(),
                "C_t0_shifted": shifted_tab.C[0].tolist(),
            }
            curves[name] = (ex_mean, shifted_tab.C[0])
            ctx.log(
                "%-5s %-18s ADE %.3f FDE %.3f | exch %.3f | shifted %.3f [%.3f, %.3f]",
                b, name, ade, fde, cov.mean(), shifted.rate, *shifted.interval,
            )  # fmt: skip
        # the LSTMs' training logs, as the checkpoints hold them (no timings)
        r["training"] = {
            name: {"train_log": i["train_log"]} for name, i in info.items() if "train_log" in i
        }
        return r, curves

    def figures(self, prep: Prepared, res: EthucyResults, ctx: Context) -> None:
        from cpjax.plots.studies import ethucy_radii

        ethucy_radii(res.curves, self.config.delta, ctx.out / "radius_vs_horizon.png")

    def report(self, prep: Prepared, res: EthucyResults, wall_s: float) -> Report:
        from cpjax.io import dumps_strict
        from cpjax.provenance import provenance
        from cpjax.results.schema import document, region_map

        cfg = self.config
        head = {"obs": cfg.obs, "pred": cfg.pred, "delta": cfg.delta, "num_agents": cfg.agents}
        legacy = {  # the layout experiments/ethucy_coverage.py wrote
            "experiment": "ethucy_coverage",
            **head,
            "results": res.results,
            "provenance": provenance(cfg.to_dict(), cfg.seed, wall_s),
        }
        k_min = min_calibration_size(cfg.delta, cfg.pred)

        def finite(c: list[float]) -> list[float | None]:
            return [x if np.isfinite(x) else None for x in c]

        regions = []
        for b, r in res.results.items():
            names = list(r["models"])
            regions.append(
                region_map(
                    f"{b}: C_{{τ|0}} per predictor, exchangeable (mean of {cfg.reps} halves) "
                    f"and shifted (δ = {cfg.delta:g})",
                    [finite(m[k]) for m in r["models"].values()
                     for k in ("C_t0_exchangeable_mean", "C_t0_shifted")],
                    "predictor (setting)",
                    "τ (0.4 s steps)",
                    [f"{n} ({s})" for n in names for s in ("exch.", "shifted")],
                    note=f"blank: C = ∞ (a calibration half of K < {k_min} windows)",
                )
            )  # fmt: skip
        summary = [
            f"{b} {name}: ADE {m['ade_m']:.3f} m, exchangeable coverage "
            f"{m['exchangeable']['coverage_mean']:.3f}, shifted {m['shifted']['rate']:.3f} "
            f"(guaranteed ≥ {1 - cfg.delta:.2f})"
            for b, r in res.results.items()
            for name, m in r["models"].items()
        ]
        doc = document(
            "ethucy",
            [],  # no episodes: the study's numbers are its fields below
            title=TITLE,
            regions=regions,
            summary=summary,
            predictor=prep.predictor_info,
            **head,
            min_calibration_size=k_min,
            results=res.results,
        )
        texts = {
            "table.md": markdown(cfg, res, wall_s),
            "coverage.json": dumps_strict(legacy, indent=2) + "\n",
        }
        return Report(doc, texts)


def markdown(cfg: EthucyConfig, res: EthucyResults, wall_s: float) -> str:
    """The study's table.md."""
    delta, T = cfg.delta, cfg.pred
    kmin = min_calibration_size(delta, T)
    lines = [
        f"# {TITLE}",
        "",
        f"{cfg.obs} observed -> {T} predicted samples (0.4 s), focal pedestrian + "
        f"{cfg.agents - 1} nearest neighbours, δ = {delta} over τ = 1..{T} (δ̄ = δ/{T}). "
        f"LSTMs trained {cfg.epochs} epochs on ≤ {cfg.max_train} train windows. Guaranteed "
        f"joint coverage {1 - delta:.2f}.",
        "",
        "| benchmark | predictor | ADE (m) | FDE (m) | exchangeable coverage (mean ± s.e.) "
        "| shifted coverage [95 % CI] |",
        "|---|---|---|---|---|---|",
    ]
    for b, r in res.results.items():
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
        f"Finite regions need K ≥ {kmin} calibration windows at δ = {delta}, T = {T} "
        "(Lemma 1): a held-out half smaller than that gives C = ∞ and trivial coverage, "
        "marked in the table.",
        "",
        "Shifted coverage may fall short: the held-out scene is a different place "
        "with different crowds, so its scores are not exchangeable with the train "
        "scenes' (Lemma 1's assumption).",
        "",
        f"Written by `cpjax reproduce ethucy` in {wall_s:.0f} s.",
        "",
    ]
    return "\n".join(lines)
