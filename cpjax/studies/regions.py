"""The regions study: regions beyond the union bound on scenario-1 data, and ACI under a
distribution shift (:class:`~cpjax.studies.config.RegionsConfig`).

1. Radius against horizon at t = 0 (τ = 1..T) and for the one-step regions, at δ over
   T = H steps: Bonferroni (Theorem 1, δ/T per cell, every calibration recording)
   against joint regions (one conformal quantile of max_τ R_τ/σ_τ) with simple (per-τ
   quantile) and optimised (LP) normalisers fitted on ``joint_fit`` of the calibration
   recordings and calibrated on the others. Empirical joint coverage on the test
   recordings, over ``reps`` seeded fit/calibration partitions.
2. Under shift: test scenes whose pedestrians walk ``shift_speed`` times faster than in
   the calibration data. Fixed Bonferroni regions against ACI run over the stream of
   shifted episodes, one ACI per horizon τ.
3. With ``ethucy`` (an ETH/UCY folder): per benchmark, fixed regions calibrated on its
   train scenes against ACI over its held-out scene's windows in time order.

No robot is planned: the study has no episode cells (``metrics.json``'s ``cells`` is
empty); its results are the radii, coverage and miscoverage in ``metrics.json``'s own
fields, its region maps, ``table.md`` and the figures ``radius_vs_horizon.png`` and
``aci.png``. ``regions.json`` keeps the layout ``experiments/regions.py`` wrote.

    cpjax reproduce regions [--quick] [--predictor cv|lstm|social_lstm] [--data ETHUCY]
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from cpjax.conformal import (
    aci,
    aci_stream,
    calibration_scores,
    coverage_from_scores,
    joint_table,
    table_from_scores,
)
from cpjax.data import Trajectories, split_indices
from cpjax.predictors.base import Predictor
from cpjax.predictors.config import TrainConfig
from cpjax.studies.base import Calibration, Context, Data, Prepared, Report, TrainedStudy
from cpjax.studies.cache import PredictorSpec
from cpjax.studies.config import RegionsConfig
from cpjax.studies.scenes import shifted_sim

__all__ = ["ETHUCY", "JOINT", "RegionsConfig", "RegionsResults", "RegionsStudy", "ethucy_shift"]

TITLE = "Regions beyond the union bound (scenario 1)"
#: the joint regions compared with Bonferroni: name → normaliser of ``joint_table``
JOINT = {"joint_simple": "quantile", "joint_lp": "lp"}
#: the ETH/UCY setting: 8 observed → 12 predicted samples (Δ = 0.4 s), 3 pedestrians per
#: window, the train scenes' windows at stride 2; a window's frames are 10 apart
ETHUCY: dict[str, int] = {"obs": 8, "pred": 12, "agents": 3, "train_stride": 2}
#: the raw files' frames per 0.4 s sample
FRAMES_PER_SAMPLE = 10.0


def ethucy_shift(
    root: str | Path, pred: Predictor, delta: float, gamma: float, window: int
) -> dict[str, dict[str, Any]]:
    """Per benchmark of the ETH/UCY folder ``root``: fixed Bonferroni regions calibrated
    on its train scenes against ACI (step ``gamma``, ``window`` scores) over the
    held-out scene's windows in time order, each τ-step score revealed τ samples after
    its window's split frame. Returns benchmark → its miscoverage per τ and joint."""
    from cpjax.data.ethucy import BENCHMARKS, load_benchmark, read_scene, scene_grid, windows
    from cpjax.io import read_json

    T, e = ETHUCY["pred"], ETHUCY
    out = {}
    root = Path(root)
    splits = read_json(root / "splits.json", "the ETH/UCY splits file")["benchmarks"]
    for b in BENCHMARKS:
        tr = load_benchmark(root, b, "train", num_agents=e["agents"], stride=e["train_stride"])
        R_tr = np.asarray(calibration_scores(pred, tr, T, T)[0], np.float64)[:, 0, :]
        R_parts: list[np.ndarray] = []
        q_parts: list[np.ndarray] = []
        for f in splits[b]["test"]:
            p, v, info = windows(scene_grid(read_scene(root / f)), e["obs"], T, e["agents"])
            te = Trajectories(p, v, dt=0.4, t0=e["obs"] - 1)
            R_parts.append(np.asarray(calibration_scores(pred, te, T, T)[0], np.float64)[:, 0, :])
            # one file after the other: offset the frames so time keeps increasing
            off = 0.0 if not q_parts else float(np.max(q_parts[-1])) + 1000.0
            q_parts.append(np.array([i["split_frame"] for i in info]) + off)
        R_te, query = np.concatenate(R_parts), np.concatenate(q_parts)
        order = np.argsort(query, kind="stable")
        R_te, query = R_te[order], query[order]
        level = delta / T
        fixed = table_from_scores(R_tr[:, None, :], level, 1).C[0]  # per-τ 1 - δ/T quantile
        reveal = query[:, None] + FRAMES_PER_SAMPLE * np.arange(1, T + 1)[None, :]
        res = aci_stream(R_te, query, reveal, level, gamma, window, warmup=R_tr)
        out[b] = {
            "windows": int(len(R_te)),
            "fixed_per_tau": (R_te > fixed[None]).mean(0).tolist(),
            "fixed_per_tau_mean": float((R_te > fixed[None]).mean()),
            "fixed_joint": float((R_te > fixed[None]).any(1).mean()),
            "aci_per_tau": res.miscoverage().tolist(),
            "aci_per_tau_mean": float(np.nanmean(res.miscoverage())),
            "target_per_tau": level,
            "gamma": gamma,
        }
    return out


@dataclasses.dataclass(frozen=True)
class RegionsResults:
    """What the study computed after the calibration.

    Attributes:
      methods: name → its radii and coverage: ``C_t0`` (the C_{τ|0}), ``C_one_step``
        (the C_{t+1|t}), ``joint_t0`` and ``one_step`` (test coverage of the two events),
        one entry per partition for the joint methods.
      summary: name → the table's row (mean radii, reduction against Bonferroni,
        coverage).
      shift: the shifted episodes' miscoverage, fixed regions against ACI.
      fixed_miscoverage, aci_miscoverage: f64[H] per τ, the figure's lines.
      ethucy: benchmark → its shifted setting (None without ``ethucy``).
    """

    methods: dict[str, dict[str, Any]]
    summary: dict[str, dict[str, Any]]
    shift: dict[str, Any]
    fixed_miscoverage: np.ndarray
    aci_miscoverage: np.ndarray
    ethucy: dict[str, dict[str, Any]] | None


@dataclasses.dataclass(frozen=True)
class RegionsStudy(TrainedStudy[RegionsConfig, Calibration, RegionsResults]):
    """The regions study: scenario 1's recordings and predictor, Bonferroni against
    joint regions on the test recordings, fixed regions against ACI under a shift."""

    config: RegionsConfig = RegionsConfig()
    name = "regions"

    @property
    def seed(self) -> int:
        return self.config.seed

    def data(self, ctx: Context) -> Data:
        """Scenario 1's ORCA recordings (the cache's) and their train/cal/test split."""
        from cpjax.sim.circle_crossing import CircleCrossingConfig

        cfg = self.config
        traj, _ = ctx.cache.orca(
            cfg.recordings, cfg.seed, CircleCrossingConfig(T=cfg.T), ctx.progress
        )
        return Data(*traj.split(list(cfg.split), seed=cfg.seed))

    def predictor_spec(self) -> PredictorSpec:
        """Scenario 1's: constant velocity, or an LSTM trained on the train split (the
        same checkpoint as scenario 1's on the same data)."""
        cfg = self.config
        return PredictorSpec(
            model=cfg.predictor,
            train=TrainConfig(epochs=cfg.epochs, seed=cfg.seed),
            tag=f"scenario1_{cfg.predictor}",
            identity=(cfg.recordings, cfg.split, cfg.seed, cfg.predictor),
        )

    def calibrate(self, predictor: Predictor, data: Data) -> Calibration:
        """Theorem 1's table from every calibration recording, with the scores
        f64[K, T, H] the joint regions are fitted and calibrated on."""
        cfg = self.config
        raw, defined = calibration_scores(predictor, data.cal, cfg.T, cfg.T)
        scores = np.asarray(raw, np.float64)
        table = table_from_scores(scores, cfg.delta, cfg.T, defined=defined)
        return Calibration(table, scores, defined)

    def episodes(self, prep: Prepared, ctx: Context) -> RegionsResults:
        cfg = self.config
        with ctx.lap("joint_regions"):
            methods, summary = self._joint(prep)
        with ctx.lap("shift"):
            shift, fixed, aci_mis = self._shift(prep, ctx)
        eth = None
        if cfg.ethucy:
            with ctx.lap("ethucy"):
                eth = ethucy_shift(
                    cfg.ethucy, prep.predictor, cfg.delta, cfg.ethucy_gamma, cfg.ethucy_window
                )
            for b, v in eth.items():
                ctx.log(
                    "ETH/UCY %s: fixed %.4f ACI %.4f (target %.4f)",
                    b, v["fixed_per_tau_mean"], v["aci_per_tau_mean"], v["target_per_tau"],
                )  # fmt: skip
            shift["note"] = "For real data, see the ETH/UCY shifted setting below"
        return RegionsResults(methods, summary, shift, fixed, aci_mis, eth)

    def _joint(self, prep: Prepared) -> tuple[dict[str, Any], dict[str, Any]]:
        """Bonferroni's and the joint methods' radii and test coverage, and their rows."""
        cfg, cal = self.config, prep.calibration
        T, delta, bonf, R_cal, defined = cfg.T, cfg.delta, cal.table, cal.scores, cal.defined
        R_test = np.asarray(calibration_scores(prep.predictor, prep.data.test, T, T)[0], np.float64)
        bonf_cov = coverage_from_scores(bonf, R_test)
        methods: dict[str, dict[str, Any]] = {
            "bonferroni": {
                "C_t0": bonf.C[0].tolist(),
                "C_one_step": bonf.C[:, 0].tolist(),
                "joint_t0": [bonf_cov.joint_t0.rate],
                "one_step": [bonf_cov.one_step.rate],
            }
        }
        radii = {"bonferroni": [np.nanmean(bonf.C[0])]}
        radii_1 = {"bonferroni": [np.nanmean(bonf.C[:, 0])]}
        parts = [cfg.joint_fit, len(prep.data.cal) - cfg.joint_fit]
        for name, norm in JOINT.items():
            m: dict[str, list] = {"C_t0": [], "C_one_step": [], "joint_t0": [], "one_step": []}
            radii[name], radii_1[name] = [], []
            for rep in range(cfg.reps):
                i_fit, i_cal = split_indices(
                    len(prep.data.cal), parts, seed=cfg.partition_seed + rep
                )
                j0 = joint_table(R_cal[i_fit], R_cal[i_cal], delta, "t0", norm, defined)
                j1 = joint_table(R_cal[i_fit], R_cal[i_cal], delta, "one_step", norm, defined)
                m["C_t0"].append(j0.table.C[0].tolist())
                m["C_one_step"].append(j1.table.C[:, 0].tolist())
                m["joint_t0"].append(coverage_from_scores(j0.table, R_test).joint_t0.rate)
                m["one_step"].append(coverage_from_scores(j1.table, R_test).one_step.rate)
                radii[name].append(np.nanmean(j0.table.C[0]))
                radii_1[name].append(np.nanmean(j1.table.C[:, 0]))
            methods[name] = m

        def row(name: str) -> dict[str, Any]:
            r0, r1 = np.mean(radii[name]), np.mean(radii_1[name])
            c0 = np.asarray(methods[name]["joint_t0"])
            c1 = np.asarray(methods[name]["one_step"])
            return {
                "mean_radius_t0_m": float(r0),
                "mean_radius_one_step_m": float(r1),
                "reduction_vs_bonferroni_t0": float(1 - r0 / np.mean(radii["bonferroni"])),
                "reduction_vs_bonferroni_one_step": float(1 - r1 / np.mean(radii_1["bonferroni"])),
                "joint_coverage_t0_mean": float(c0.mean()),
                "joint_coverage_t0_min": float(c0.min()),
                "one_step_coverage_mean": float(c1.mean()),
            }

        summary = {k: row(k) for k in methods}
        summary["bonferroni"]["joint_coverage_t0_interval"] = list(bonf_cov.joint_t0.interval)
        return methods, summary

    def _shift(self, prep: Prepared, ctx: Context) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
        """Fixed Bonferroni regions against ACI on the shifted episodes."""
        from cpjax.sim.circle_crossing import CircleCrossingConfig

        cfg, cal = self.config, prep.calibration
        T, delta, bonf = cfg.T, cfg.delta, cal.table
        base = CircleCrossingConfig(T=T)  # the unshifted speeds, for the description
        sim = shifted_sim(T, cfg.shift_speed)  # the shift study's kind of level (studies.scenes)
        shifted, _ = ctx.cache.orca(cfg.shift_episodes, cfg.shift_seed, sim, ctx.progress)
        raw = calibration_scores(prep.predictor, shifted, T, T)[0]
        R_shift = np.asarray(raw, np.float64)[:, 0, :]  # τ-step scores at t = 0: [M, T]
        fixed_mis = (R_shift > bonf.C[0][None]).mean(axis=0)
        fixed_joint = float((R_shift > bonf.C[0][None]).any(axis=1).mean())
        # a stream of episodes: each episode's τ-step score is revealed after the episode,
        # so every horizon has lag one episode: run ACI per horizon column
        level = delta / T  # per-horizon target, the same δ̄ as the Bonferroni cells
        warm = cal.scores[:, 0]  # [K, H]
        runs = [
            aci(R_shift[:, [k]], level, cfg.aci_gamma, cfg.aci_window, warmup=warm[:, [k]])
            for k in range(T)
        ]
        aci_mis = np.array([r.miscoverage()[0] for r in runs])
        p = base.pref_speed
        shift = {
            "shift": f"test pedestrians prefer {p * cfg.shift_speed:g} m/s (max "
            f"{base.orca.max_speed * cfg.shift_speed:g}) instead of {p:.1f} m/s",
            "episodes": int(R_shift.shape[0]),
            "per_horizon_target": level,
            "fixed_bonferroni_miscoverage_per_tau": fixed_mis.tolist(),
            "fixed_bonferroni_joint_miscoverage_t0": fixed_joint,
            "aci_miscoverage_per_tau": aci_mis.tolist(),
            "aci_mean_abs_error_to_target": float(np.mean(np.abs(aci_mis - level))),
            "note": (
                "ETH/UCY's shifted setting needs the ETH/UCY folder (--data), not given; "
                "this shift is made with our own simulator instead"
            ),
        }
        return shift, fixed_mis, aci_mis

    def figures(self, prep: Prepared, res: RegionsResults, ctx: Context) -> None:
        from cpjax.plots.studies import regions_radii, regions_shift

        cfg = self.config
        joint = {
            name: (np.array(res.methods[name]["C_t0"], float),
                   np.array(res.methods[name]["C_one_step"], float))
            for name in JOINT
        }  # fmt: skip
        C = np.asarray(prep.calibration.table.C)
        regions_radii(C, joint, cfg.reps, cfg.delta, ctx.out / "radius_vs_horizon.png")
        level = cfg.delta / cfg.T
        regions_shift(
            res.fixed_miscoverage, res.aci_miscoverage, level, cfg.shift_speed, ctx.out / "aci.png"
        )

    def report(self, prep: Prepared, res: RegionsResults, wall_s: float) -> Report:
        from cpjax.io import dumps_strict
        from cpjax.provenance import provenance
        from cpjax.results.schema import document, region_map, table_region_map

        cfg, table = self.config, prep.calibration.table
        legacy = {  # the layout experiments/regions.py wrote
            "experiment": "regions",
            "ethucy_shift": res.ethucy,
            "predictor": prep.predictor.config(),
            "delta": cfg.delta,
            "T": cfg.T,
            "summary": res.summary,
            "methods": res.methods,
            "shift": res.shift,
            "provenance": provenance(cfg.to_dict(), cfg.seed, wall_s),
        }
        names = list(res.methods)
        mean = {k: np.nanmean(np.array(v["C_t0"], float).reshape(-1, cfg.T), 0) for k, v in
                res.methods.items()}  # fmt: skip
        mean1 = {k: np.nanmean(np.array(v["C_one_step"], float).reshape(-1, cfg.T), 0) for k, v
                 in res.methods.items()}  # fmt: skip
        s = res.summary
        doc = document(
            "regions",
            [],  # no episodes: the study's numbers are its fields below
            title=TITLE,
            regions=[
                table_region_map(
                    table.to_dict(),
                    f"Bonferroni C_{{t+κ|t}} (Theorem 1, δ = {table.delta:g}, K = {table.K})",
                ),
                region_map(
                    "C_{τ|0} per method (joint: the mean over the partitions)",
                    [mean[k].tolist() for k in names],
                    "regions",
                    "κ (steps ahead)",
                    names,
                ),
                region_map(
                    "C_{t+1|t} per method (joint: the mean over the partitions)",
                    [mean1[k].tolist() for k in names],
                    "regions",
                    "t + 1 (the step predicted)",
                    names,
                ),
            ],  # fmt: skip
            summary=[
                f"predictor: {prep.predictor_info['name']}",
                f"δ = {cfg.delta:g}, T = H = {cfg.T}",
                "joint coverage at t = 0 (mean): "
                + ", ".join(f"{k} {v['joint_coverage_t0_mean']:.3f}" for k, v in s.items())
                + f" (guaranteed ≥ {1 - cfg.delta:.2f})",
                f"under shift ×{cfg.shift_speed:g}: fixed joint miscoverage at t = 0 "
                f"{res.shift['fixed_bonferroni_joint_miscoverage_t0']:.3f}, ACI mean per-τ "
                f"{float(np.mean(res.aci_miscoverage)):.4f} (target {cfg.delta / cfg.T:g})",
            ],
            predictor=prep.predictor_info,
            table=table.to_dict(),
            delta=cfg.delta,
            T=cfg.T,
            rows=res.summary,
            methods=res.methods,
            shift=res.shift,
            ethucy_shift=res.ethucy,
        )
        texts = {
            "table.md": markdown(cfg, prep.predictor.config()["name"], res, wall_s),
            "regions.json": dumps_strict(legacy, indent=2) + "\n",
        }
        return Report(doc, texts)


def markdown(cfg: RegionsConfig, predictor: str, res: RegionsResults, wall_s: float) -> str:
    """The study's table.md."""
    delta, T, level = cfg.delta, cfg.T, cfg.delta / cfg.T
    n_cal, n_test = cfg.split[1], cfg.split[2]
    lines = [
        f"# {TITLE}",
        "",
        f"Predictor: {predictor}. δ = {delta}, T = H = {T}. Bonferroni uses all "
        f"{n_cal} calibration recordings; the joint regions fit σ on {cfg.joint_fit} and "
        f"calibrate q on the other {n_cal - cfg.joint_fit} ({cfg.reps} seeded partitions). "
        f"Coverage on {n_test} test recordings.",
        "",
        "| regions | mean C_{τ|0} (m) | vs Bonferroni | joint coverage at t = 0 (mean, min) | "
        "mean C_{t+1|t} (m) | vs Bonferroni | one-step joint coverage |",
        "|---|---|---|---|---|---|---|",
    ]
    for k, v in res.summary.items():
        d0 = -100 * v["reduction_vs_bonferroni_t0"]
        d1 = -100 * v["reduction_vs_bonferroni_one_step"]
        lines.append(
            f"| {k} | {v['mean_radius_t0_m']:.3f} | {d0:+.0f} % "
            f"| {v['joint_coverage_t0_mean']:.3f}, {v['joint_coverage_t0_min']:.3f} | "
            f"{v['mean_radius_one_step_m']:.4f} | {d1:+.0f} % | "
            f"{v['one_step_coverage_mean']:.3f} |"
        )
    sh, fixed, aci_mis = res.shift, res.fixed_miscoverage, res.aci_miscoverage
    lines += [
        "",
        f"Guaranteed joint coverage: ≥ {1 - delta:.2f} for every row.",
        "",
        f"## Under shift (pedestrians {cfg.shift_speed:g}x faster than in calibration)",
        "",
        f"Per-τ target miscoverage δ/T = {level:g}. Fixed Bonferroni regions: mean "
        f"per-τ miscoverage {fixed.mean():.4f}, joint miscoverage at t = 0 "
        f"{sh['fixed_bonferroni_joint_miscoverage_t0']:.3f} (promised ≤ {delta}). ACI (γ = "
        f"{cfg.aci_gamma:g}, window {cfg.aci_window}) over {sh['episodes']} shifted episodes: "
        f"mean per-τ miscoverage {aci_mis.mean():.4f} (mean |error| to target "
        f"{sh['aci_mean_abs_error_to_target']:.4f}).",
        "",
        sh["note"] + ".",
        "",
    ]
    if res.ethucy is not None:
        e = ETHUCY
        lines += [
            "## ETH/UCY shifted setting (calibrate on the train scenes, test on the held-out"
            " scene)",
            "",
            f"Predictor {predictor}, {e['obs']} -> {e['pred']} samples, per-τ target "
            f"δ/{e['pred']} = {delta / e['pred']:.4f}; ACI runs over the held-out scene's "
            "windows in time order, each τ-step score revealed only τ samples after its "
            "window's split frame.",
            "",
            "| benchmark | windows | fixed: mean per-τ miscoverage | fixed: joint miscoverage "
            "| ACI: mean per-τ miscoverage |",
            "|---|---|---|---|---|",
        ]
        for b, v in res.ethucy.items():
            lines.append(
                f"| {b} | {v['windows']} | {v['fixed_per_tau_mean']:.4f} | "
                f"{v['fixed_joint']:.3f} | {v['aci_per_tau_mean']:.4f} |"
            )
    lines += ["", f"Written by `cpjax reproduce regions` in {wall_s:.0f} s.", ""]
    return "\n".join(lines)
