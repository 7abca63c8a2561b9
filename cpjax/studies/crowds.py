"""A robot among real crowds (issue #28; docs/crowds.md): the conformal-MPC peers'
protocol on ETH/UCY with the cached Trajectron++ forecasts, and the same scenes at scale.

Per scene of the config:

* **Calibration, leave one scene out.** Theorem 1's Bonferroni table over the
  T = steps − warmup mission steps (85 in the protocol) needs K ≥ 1699 runs at δ = 0.05;
  the time before the protocol's first start holds 63 twelve-step runs. So each scene's
  table is calibrated on every run of the *other* calibration scenes (their forecasts
  aligned with their own runs, :func:`~cpjax.episodes.crowd_runs.scene_scores`): no
  calibration step is a step of the scene tested. Exchangeability across scenes is the
  assumption the verdicts test.
* **The protocol runs.** The scene's start pose and goal from each start time
  (:func:`~cpjax.data.crowds.protocol_tasks`). The peers' first 15 steps only observe,
  with the robot standing at its start; here the mission starts at the end of that
  warm-up (start time + 15, the robot at its start pose) and the policies are warmed up
  on the calibration scores instead, so the warm-up steps, which the peers' metrics
  leave out, are not simulated. Goal steps read on the peers' 100-step clock (+15).
* **At scale.** ``episodes`` seeded runs across the scene's walkable area and start
  times (:func:`~cpjax.data.crowds.random_tasks`), run ``chunk`` at a time so that the
  aligned forecasts fit in memory.

The predictor is the cached Trajectron++ forecasts (the default), cpjax's constant
velocity on the replayed tracks (from every observation of its window, as the LSTMs), or
one of cpjax's LSTMs (``predictor = "lstm"`` or ``"social_lstm"``): trained once through
the study cache on the ETH/UCY scenes that are none of the study's scenes or calibration
scenes (calibration and test scenes are never training scenes), on 8-step windows at the
protocol's step, with early stopping on those scenes' val parts; its forecasts of every
scene are made once from the same 8-step windows
(:func:`~cpjax.predictors.windowed.window_forecasts`) and served to the calibration runs
and the closed loop alike.

Every run is cpjax's SQP (the ``condensed`` batch backend by default) on the bicycle
with the protocol's speed limits, or on the peers' unicycle (``robot = "unicycle"``;
:func:`~cpjax.episodes.crowd_runs.crowd_mpc`) under each region policy of the config:
Bonferroni's fixed table, the joint LP table, ACI (ACP-MPC), ECP-MPC's egocentric ACI
on the robot's planned positions (:class:`~cpjax.episodes.crowd_policies.EgocentricACI`)
and the conformal controller (docs/crowds.md).

Each finished (part, scene, policy) cell is appended to ``cells.jsonl`` as it
completes (with the per-run vectors the paired tests need) and a rerun of the same
config skips it; ``metrics.json`` and ``table.md`` are written from all cells at the end.
"""

from __future__ import annotations

import dataclasses
import time
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from cpjax.conformal.table import RegionTable
from cpjax.results.schema import upgrade
from cpjax.studies.base import Calibration, Context, Prepared, Report, Study
from cpjax.studies.cache import StudyCache, cache_key
from cpjax.studies.config import CrowdsConfig

__all__ = ["CrowdsConfig", "CrowdsStudy", "paired_runs", "scene_seed"]


def scene_seed(seed: int, scene: str) -> int:
    """The at-scale tasks' seed of ``scene``: its own stream, whatever the scene order."""
    return (int(seed) * 1_000_003 + zlib.crc32(scene.encode())) % 2**31


@dataclasses.dataclass(frozen=True)
class CrowdData:
    """The scenes' forecasts and tracks (:mod:`cpjax.data.crowds`), by scene, and the
    study cache that keeps the calibration's scores and joint tables (None: calibrate
    afresh every time)."""

    forecasts: dict[str, Any]
    tracks: dict[str, Any]
    cache: StudyCache | None = None


#: what cpjax's own predictors (constant velocity, the LSTMs) see of a scene: every
#: observation of the 8-step window, a pedestrian's first one too
#: (:data:`cpjax.predictors.windowed.HISTORIES`; the runs show it from its first forecast)
FORECAST_HISTORY = "observed"


@dataclasses.dataclass(frozen=True)
class CrowdModel:
    """cpjax's predictor of the crowd runs (a trained LSTM, or constant velocity): the
    model and its forecasts of every scene the study reads
    (:class:`~cpjax.predictors.external.SceneForecasts`, by scene)."""

    predictor: Any
    forecasts: dict[str, Any]


@dataclasses.dataclass(frozen=True)
class CrowdCalibration(Calibration):
    """Per test scene its table (leave one scene out) and the calibration scores it was
    made from, f32[K, T, H] (ACI's warm-up), and which scenes they came from; and its
    joint table (when a policy needs it)."""

    tables: dict[str, Any] = dataclasses.field(default_factory=dict)
    cal_scores: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    sources: dict[str, dict[str, int]] = dataclasses.field(default_factory=dict)
    joint: dict[str, Any] = dataclasses.field(default_factory=dict)

    def table_for(self, scene: str, policy: str) -> RegionTable:
        """The table a policy's cell of ``scene`` plans from and is judged against: the
        joint table for "joint", else the Bonferroni table."""
        return self.joint[scene] if policy == "joint" else self.tables[scene]


@dataclasses.dataclass(frozen=True)
class CrowdCells:
    """Every cell's row, in the config's order, and how many this run computed."""

    cells: list[dict[str, Any]]
    computed: int


def joint_regions(R: np.ndarray, delta: float, seed: int) -> RegionTable:
    """The joint table over every (t, κ) cell at ``delta`` of the calibration scores
    R f[K, T, H]: LP-optimised normalisers fitted on a seeded half of the runs, the
    quantile of the normalised maxima on the other half (:func:`joint_table`)."""
    from cpjax.conformal.joint import joint_table

    idx = np.random.default_rng(seed).permutation(len(R))
    half = len(R) // 2
    return joint_table(R[idx[:half]], R[idx[half:]], delta, cells="all", normaliser="lp").table


#: bump when the calibration scores' or the joint table's code (or their files' form)
#: changes what they hold: the cached ones (:meth:`CrowdsStudy.calibrate`) are then made
#: afresh
CAL_CACHE_VERSION = 2


def _cached(cache: StudyCache | None, name: str, make: Any, required: tuple[str, ...]) -> Any:
    """``make()``'s arrays, kept as ``crowds_calibration/<name>.npz`` in ``cache``
    (:meth:`StudyCache.arrays`; None: made every time)."""
    if cache is None:
        return make()
    return cache.arrays(f"crowds_calibration/{name}", make, required)


def paired_runs(ref: dict[str, list], other: dict[str, list]) -> dict[str, Any]:
    """Exact two-sided sign tests of ``other`` against ``ref`` on the same runs (their
    per-run vectors ``violated``, ``collided``, ``reached``): the runs only one of the
    two violated / collided in / reached the goal in (McNemar's test)."""
    from cpjax.stats import sign_test

    out = {}
    for key in ("violated", "collided", "reached"):
        a, b = np.asarray(other[key], bool), np.asarray(ref[key], bool)
        if a.shape != b.shape:
            raise ValueError(f"paired runs must be the same runs; got {a.shape} and {b.shape}.")
        only_o, only_r = int((a & ~b).sum()), int((~a & b).sum())
        out[key] = {
            "only_policy": only_o,
            "only_reference": only_r,
            "p_value": sign_test(only_o, only_r),
        }
    return out


@dataclasses.dataclass(frozen=True)
class CrowdsStudy(Study[CrowdsConfig, CrowdData, CrowdModel | None, CrowdCalibration, CrowdCells]):
    """The peers' protocol runs and the at-scale runs (see the module docstring)."""

    config: CrowdsConfig = CrowdsConfig()
    name = "crowds"

    @property
    def seed(self) -> int:
        return self.config.seed

    # -- data, predictor, calibration ---------------------------------------------------

    def data(self, ctx: Context) -> CrowdData:
        from cpjax.data.crowds import load_forecasts, scene_tracks

        cfg = self.config
        if not cfg.forecasts:
            raise ValueError(
                "the crowds study needs the folder of the cached Trajectron++ forecasts: pass "
                "--data PATH/trajectronpp_forecasts (or set forecasts in the config file)."
            )
        if cfg.trains and not cfg.ethucy:
            raise ValueError(
                f"predictor {cfg.predictor!r} is trained on the raw ETH/UCY scenes that are "
                "none of the crowd scenes: pass --ethucy PATH (the ETH/UCY folder with "
                "splits.json) or set ethucy in the config file."
            )
        folder = Path(cfg.forecasts)
        fcs, tracks = {}, {}
        for s in dict.fromkeys(cfg.scenes + cfg.calibration_scenes):
            fcs[s] = load_forecasts(folder, s, cfg.protocol.dt)
            tracks[s] = scene_tracks(fcs[s])
        return CrowdData(fcs, tracks, ctx.cache)

    def predictor(self, data: CrowdData, ctx: Context) -> tuple[CrowdModel | None, dict[str, Any]]:
        """The LSTM (trained on the ETH/UCY scenes that are none of the study's, or read
        from the cache) or constant velocity, and its forecasts of every scene; no
        predictor object for the cached forecasts. And what the report records of it."""
        cfg = self.config
        if cfg.trains:
            return self._train(data, ctx)
        if cfg.predictor == "cv":
            from cpjax.predictors import ConstantVelocity

            cv = ConstantVelocity()
            forecasts = self._scene_forecasts(cv, data)
            info: dict[str, Any] = {
                "name": "constant velocity (every observation of its 8-step window)"
            }
            return CrowdModel(cv, forecasts), {**info, "history": FORECAST_HISTORY}
        info = {
            "name": "trajectron++ (cached forecasts)",
            "source": cfg.forecasts,
            "files": {s: fc.path for s, fc in data.forecasts.items()},
        }
        return None, info

    def _scene_forecasts(self, predictor: Any, data: CrowdData) -> dict[str, Any]:
        """``predictor``'s forecasts of every scene from its 8-step windows, with every
        observation in them (:data:`FORECAST_HISTORY`)."""
        from cpjax.data.crowds import HISTORY
        from cpjax.predictors.windowed import window_forecasts

        return {
            s: window_forecasts(predictor, tr, HISTORY, self.config.H, history=FORECAST_HISTORY)
            for s, tr in data.tracks.items()
        }

    def training_windows(self, dt: float) -> tuple[Any, Any, Any]:
        """(split, train, val): the ETH/UCY scenes the LSTM may train on
        (:func:`~cpjax.data.ethucy.scene_split`: none of the study's scenes or
        calibration scenes) and their train and val windows of the crowd runs' history +
        the protocol's horizon at step ``dt``, as the ETH/UCY study cuts them."""
        from cpjax.data import subsample
        from cpjax.data.crowds import HISTORY
        from cpjax.data.ethucy import load_files, scene_split

        cfg, lc = self.config, self.config.lstm
        split = scene_split(
            cfg.ethucy, tuple(dict.fromkeys(cfg.scenes + cfg.calibration_scenes)), lc.scenes
        )
        tr, va = (
            load_files(list(files), HISTORY, cfg.H, lc.agents, dt, lc.stride, {"split": part})
            for part, files in (("train", split.train), ("val", split.val))
        )
        return split, subsample(tr, lc.max_train, lc.seed), subsample(va, lc.max_val, lc.seed)

    def predictor_spec(self) -> Any:
        """The LSTM's spec: the config's training, cached as ``crowds_<model>``, keyed by
        the training scenes and windows' sizes besides the windows' content."""
        from cpjax.data.crowds import HISTORY
        from cpjax.predictors.config import TrainConfig
        from cpjax.studies.cache import PredictorSpec

        cfg, lc = self.config, self.config.lstm
        return PredictorSpec(
            model=cfg.predictor,
            train=TrainConfig(epochs=lc.epochs, seed=lc.seed, patience=lc.patience),
            tag=f"crowds_{cfg.predictor}",
            identity=("crowds", HISTORY, cfg.H, lc.agents),
            architecture={"hidden": lc.hidden},
        )

    def _train(self, data: CrowdData, ctx: Context) -> tuple[CrowdModel, dict[str, Any]]:
        from cpjax.data.crowds import HISTORY
        from cpjax.predictors import ConstantVelocity
        from cpjax.predictors.metrics import focal_ade_fde

        cfg = self.config
        dts = {s: tr.dt for s, tr in data.tracks.items()}
        if any(abs(dt - cfg.protocol.dt) > 1e-12 for dt in dts.values()):
            raise ValueError(
                f"the scenes' tracks are at {dts} s per step, the protocol at "
                f"{cfg.protocol.dt} s: load the forecasts with the protocol's step."
            )
        split, train, val = self.training_windows(cfg.protocol.dt)
        ctx.log(
            "%s: %d train / %d val windows of %s", cfg.predictor, len(train), len(val),
            ", ".join(split.scenes),
        )  # fmt: skip
        spec = self.predictor_spec()
        pred, info = ctx.cache.predictor(spec, train, ctx.progress, val=val)
        ckpt = ctx.cache.checkpoint_dir(spec, train, val)
        start = time.perf_counter()
        forecasts = self._scene_forecasts(pred, data)
        ade, cv = (
            dict(zip(("ade_m", "fde_m"), focal_ade_fde(p, val, cfg.H), strict=True))
            for p in (pred, ConstantVelocity())
        )
        info = {
            **info,
            "name": f"{cfg.predictor} (trained on ETH/UCY scenes none of the study's)",
            # what keys the cells: the checkpoint (its training config and the windows'
            # digests) and the parameters it holds
            "identity": {
                "checkpoint": ckpt.name,
                "params_sha256": _params_sha256(ckpt),
                "history": FORECAST_HISTORY,
            },
            "training_scenes": list(split.scenes),
            "excluded": {b: list(v) for b, v in split.excluded.items()},
            "windows": {"train": len(train), "val": len(val), "obs": HISTORY, "pred": cfg.H},
            "dt": train.dt,
            "val_accuracy": {"model": ade, "constant_velocity": cv},
            "forecast_wall_s": round(time.perf_counter() - start, 2),
        }
        ctx.log(
            "%s: val ADE %.3f FDE %.3f (constant velocity %.3f / %.3f)", cfg.predictor,
            ade["ade_m"], ade["fde_m"], cv["ade_m"], cv["fde_m"],
        )  # fmt: skip
        return CrowdModel(pred, forecasts), info

    def calibrate(self, predictor: CrowdModel | None, data: CrowdData) -> CrowdCalibration:
        """Per test scene the Bonferroni table of the other calibration scenes' scores
        (and the joint LP table when a policy needs it). The scores of each calibration
        scene and each joint table are kept in the study cache
        (``crowds_calibration/``), keyed by the content of the forecasts they were made
        from and every setting that changes them (:meth:`_cal_keys`), so a rerun or a
        resumed run reads them back instead of recomputing them (about 4 minutes)."""
        from cpjax.conformal import table_from_scores
        from cpjax.conformal.table import table_arrays, table_of_arrays
        from cpjax.data.crowds import calibration_tasks
        from cpjax.episodes.crowd_runs import scene_scores

        cfg = self.config
        T, H = cfg.T, cfg.H
        keys = self._cal_keys(predictor, data)
        scores = {}
        for s in cfg.calibration_scenes:

            def make(s=s):
                tr = data.tracks[s]
                tasks = calibration_tasks(tr, tr.num_steps, T, H, stride=cfg.cal_stride)
                R = scene_scores(
                    data.forecasts[s], tr, tasks, T, H, cfg.chunk, cfg.predictor,
                    None if predictor is None else predictor.forecasts[s],
                )  # fmt: skip
                return {"R": R}

            scores[s] = _cached(data.cache, f"scores_{s}_{keys[s]}", make, ("R",))["R"]
        tables, cal, sources, joint = {}, {}, {}, {}
        for s in cfg.scenes:
            others = [c for c in cfg.calibration_scenes if c != s]
            if not others:
                raise ValueError(
                    f"scene {s!r} has no other calibration scene; add one to calibration_scenes."
                )
            R = np.concatenate([scores[c] for c in others])
            tables[s] = table_from_scores(R, cfg.delta, T)
            cal[s] = R
            sources[s] = {c: len(scores[c]) for c in others}
            if "joint" in cfg.policies:
                seed = scene_seed(cfg.seed, s)
                name = "joint_" + cache_key([[keys[c] for c in others], cfg.delta, seed])

                def make_joint(R=R, seed=seed):
                    return table_arrays(joint_regions(R, cfg.delta, seed))

                kept = _cached(data.cache, name, make_joint, ("C", "table"))
                joint[s] = table_of_arrays(kept)
        first = tables[cfg.scenes[0]]
        return CrowdCalibration(first, tables=tables, cal_scores=cal, sources=sources, joint=joint)

    def _cal_keys(self, predictor: CrowdModel | None, data: CrowdData) -> dict[str, str]:
        """Per calibration scene, the cache key of its scores: a hash of the forecasts
        they are made from (the file's arrays, which the replayed tracks come from, and
        an LSTM's forecasts of the scene), the run length, horizon and stride, the
        predictor's name and :data:`CAL_CACHE_VERSION`."""
        from cpjax.io import array_digest

        cfg = self.config
        keys = {}
        for s in cfg.calibration_scenes:
            fc = data.forecasts[s]
            arrays = [fc.frame, fc.ped_id, fc.valid, fc.history, fc.pred, fc.future]
            if predictor is not None:
                sf = predictor.forecasts[s]
                arrays += [sf.ped_ids, sf.pred, sf.has, sf.anchor]
            what = [CAL_CACHE_VERSION, s, fc.dt, cfg.T, cfg.H, cfg.cal_stride, cfg.predictor]
            keys[s] = cache_key([what, array_digest(*arrays)])
        return keys

    # -- the episodes -------------------------------------------------------------------

    def _policy(self, name: str, scene: str, cal: CrowdCalibration):
        """The region policy ``name`` of ``scene``'s runs (see CrowdsConfig.policies)."""
        from cpjax.conformal import conformal_quantile
        from cpjax.episodes.crowd_policies import ConformalController, EgocentricACI
        from cpjax.episodes.policies import AdaptiveACI, FixedTable

        cfg = self.config
        table, R = cal.tables[scene], cal.cal_scores[scene]
        if name in ("bonferroni", "joint"):
            return FixedTable(cal.table_for(scene, name))
        C = table.C[np.isfinite(table.C)]
        top = float(C.max()) if cfg.aci_max_radius is None else cfg.aci_max_radius
        extra: dict[str, Any] = {"clip_levels": cfg.online_clip}
        if cfg.online_infinite_speed is not None:  # ECP's bound where the quantile is ∞
            k = np.arange(1, table.H + 1)
            extra["infinite_radius"] = cfg.online_infinite_speed * cfg.protocol.dt * k
        if name == "aci" and cfg.online_delta is None and cfg.online_window is None:
            return AdaptiveACI.matching(table, R, cfg.aci_gamma, max_radius=top, **extra)
        level = table.delta_bar if cfg.online_delta is None else cfg.online_delta
        warm = np.asarray(R[:, 0, : table.H], np.float64)  # the calibration scores at t = 0
        W = len(warm) if cfg.online_window is None else cfg.online_window
        if name == "aci":
            return AdaptiveACI(level, cfg.aci_gamma, W, warm, max_radius=top, **extra)
        if name == "egocentric":
            return EgocentricACI(level, cfg.aci_gamma, W, warm, max_radius=top, **extra)
        profile = np.minimum(np.asarray(conformal_quantile(warm, level, on_infinite="warn")), top)
        profile = np.maximum(profile, 1e-3)  # a radius profile must be > 0
        return ConformalController(
            level, cfg.controller_eta, profile, lam_max=max(1.0, top / float(profile.max()))
        )

    def _tasks(self, part: str, scene: str, data: CrowdData):
        import dataclasses as dc

        from cpjax.data.crowds import protocol_tasks, random_tasks

        cfg, p = self.config, self.config.protocol
        if part == "protocol":  # the mission starts where the peers' warm-up ends
            return [dc.replace(t, frame=t.frame + p.warmup) for t in protocol_tasks(scene, p)]
        reach = cfg.max_reach * p.v_max * p.dt * cfg.T
        return random_tasks(
            data.tracks[scene],
            cfg.episodes,
            seed=scene_seed(cfg.seed, scene),
            steps=cfg.T,
            min_distance=cfg.min_distance,
            max_distance=reach,
        )

    def run_cell(
        self,
        part: str,
        scene: str,
        data: CrowdData,
        cal: CrowdCalibration,
        ctx: Context,
        model: CrowdModel | None = None,
    ) -> dict[str, Any]:
        """Every policy of the config on the runs of (part, scene): per policy its
        BatchResult (chunks concatenated), its peers' metrics and its wall time."""
        from cpjax.episodes.crowd_runs import peer_metrics
        from cpjax.episodes.runner import BatchResult, concatenate, run_episodes
        from cpjax.episodes.unicycle import pose_state

        cfg, p = self.config, self.config.protocol
        table = cal.tables[scene]
        tasks, mpc = self.cell_setup(part, scene, data)
        planner = self.planner(mpc)
        offset = p.warmup if part == "protocol" else 0
        parts: dict[str, list[BatchResult]] = {name: [] for name in cfg.policies}
        peers: dict[str, list[dict[str, np.ndarray]]] = {name: [] for name in cfg.policies}
        walls = dict.fromkeys(cfg.policies, 0.0)
        policies = {name: self._policy(name, scene, cal) for name in cfg.policies}
        for i in range(0, len(tasks), cfg.chunk):
            ep = self.batch(scene, tasks[i : i + cfg.chunk], data)
            start = time.perf_counter()
            preds = self.predictions(scene, ep, data, model)
            share = (time.perf_counter() - start) / len(cfg.policies)
            for name in cfg.policies:
                start = time.perf_counter()
                r = run_episodes(
                    planner, None, table, ep.agents, pose_state(ep.start), ep.goal,
                    mode="closed", predictions=preds, solver=cfg.solver,
                    processes=cfg.processes, executor=ctx.executor,
                    policy=policies[name],
                )  # fmt: skip
                walls[name] += time.perf_counter() - start + share
                parts[name].append(r)
                peers[name].append(peer_metrics(r, ep, p, offset))
            ctx.log("%s/%s: %d of %d runs", part, scene, min(i + cfg.chunk, len(tasks)), len(tasks))
        drawn = (ep, preds) if len(tasks) <= cfg.chunk else None  # one chunk: drawable
        out = {}
        for name in cfg.policies:
            r = concatenate(parts[name])
            r.wall_s = walls[name]
            pm = {k: np.concatenate([d[k] for d in peers[name]]) for k in peers[name][0]}
            out[name] = (r, pm, mpc, tasks, drawn)
        return out

    def cell_setup(self, part: str, scene: str, data: CrowdData) -> tuple[list[Any], Any]:
        """The runs of (part, scene) and the robot's MPCConfig for them: the protocol's
        limits, its workspace box around the scene's tracks and the runs' starts and
        goals (:func:`~cpjax.episodes.crowd_runs.crowd_mpc`)."""
        from cpjax.episodes.crowd_runs import crowd_mpc, scene_box

        cfg = self.config
        tasks = self._tasks(part, scene, data)
        pts = np.array([t.start[:2] for t in tasks] + [t.goal for t in tasks])
        box = scene_box(data.tracks[scene], pts, cfg.box_margin)
        return tasks, crowd_mpc(cfg.mpc, cfg.protocol, box, cfg.robot)

    def planner(self, mpc: Any) -> Any:
        """The study's planner on ``mpc``: the SQP with the config's backend, receding
        horizon and agent screen."""
        from cpjax.episodes.planners import SQPPlanner

        cfg = self.config
        return SQPPlanner(mpc, solver=cfg.solver, horizon=cfg.plan_steps, screen=cfg.screen_agents)

    def batch(self, scene: str, tasks: list[Any], data: CrowdData) -> Any:
        """The runs ``tasks`` of ``scene`` as one batch of episodes, their agent columns
        padded to the runs' width (:func:`~cpjax.episodes.crowd_runs.width`)."""
        from cpjax.data.crowds import crowd_episodes
        from cpjax.episodes.crowd_runs import pad_agents, width

        ep = crowd_episodes(data.tracks[scene], tasks, self.config.T, self.config.H)
        return pad_agents(ep, width(ep.agents.num_agents))

    def predictions(
        self, scene: str, ep: Any, data: CrowdData, model: CrowdModel | None = None
    ) -> Any:
        """The config's predictor on the batch ``ep`` of ``scene`` (the cached
        forecasts, CV, or ``model``'s forecasts of the scene), as Predictions."""
        from cpjax.episodes.crowd_runs import crowd_predictor
        from cpjax.episodes.runner import Predictions

        cfg = self.config
        forecasts = None if model is None else model.forecasts[scene]
        fc = crowd_predictor(
            cfg.predictor, data.forecasts[scene], ep, data.tracks[scene], forecasts
        )
        return Predictions.of(fc, ep.agents, cfg.T, cfg.H)

    def record(
        self,
        part: str,
        scene: str,
        name: str,
        r: Any,
        table: RegionTable,
        mpc: Any,
        drawn: Any,
        ctx: Context,
    ) -> Path:
        """The cell's per-episode records for the report (:func:`record_cell`; returns
        the record's path): the
        numbers of every run and, for the first policy where its runs were one chunk (the
        protocol's), the scene at the closest approach of its two worst runs and an
        animation of the worst (the drawings are kept to the reference policy: each
        crowd GIF is about 0.4 MB, and ``cpjax report --embed`` puts them in the page)."""
        from cpjax.report.record import record_cell

        first = name == self.config.policies[0]
        scene_obj = None
        if first and drawn is not None and len({tuple(g) for g in drawn[0].goal}) == 1:
            from cpjax.plots.figures import Scene

            ep, preds = drawn
            goal = tuple(float(g) for g in ep.goal[0])
            tol = self.config.protocol.goal_tolerance
            scene_obj = Scene(ep.agents, preds, table, goal, tol, tuple(mpc.box), None)
        label = {"part": part, "scene": scene, "policy": name}
        return record_cell(ctx.out, label, r, table, scene_obj, worst=2, gif=first, gif_dpi=48)

    def episodes(
        self, prep: Prepared[CrowdData, CrowdModel | None, CrowdCalibration], ctx: Context
    ) -> CrowdCells:
        from cpjax.episodes.metrics import Metrics
        from cpjax.io import append_jsonl, read_jsonl
        from cpjax.report.record import record_ref

        cfg, data, cal = self.config, prep.data, prep.calibration
        jsonl = ctx.out / "cells.jsonl"
        done = {row["id"]: row for row in read_jsonl(jsonl)}
        parts = ["protocol"] + (["scale"] if cfg.episodes > 0 else [])
        scenes = {"protocol": cfg.scenes, "scale": cfg.scale_scenes or cfg.scenes}
        model = prep.predictor_info.get("identity") if cfg.trains else None
        ids = {
            (part, s, name): cache_key([cell_fields(cfg, part, model), part, s, name])
            for part in parts
            for s in scenes[part]
            for name in cfg.policies
        }
        computed = 0
        for part in parts:
            for s in scenes[part]:
                if all(ids[part, s, name] in done for name in cfg.policies):
                    continue
                with ctx.lap(f"{part}: {s}"):
                    runs = self.run_cell(part, s, data, cal, ctx, prep.predictor)
                for name, (r, pm, mpc, tasks, drawn) in runs.items():
                    table = cal.table_for(s, name)
                    row = cell_row(part, s, name, r, pm, table, tasks)
                    row["id"] = ids[part, s, name]
                    row["calibration"] = cal.sources[s]
                    row["mpc"] = {k: getattr(mpc, k) for k in ROBOT_FIELDS}
                    # the record first, so that its row names it ({"file", "digest"}): a
                    # run resumed after an interruption lists the records of the cells it
                    # reads back (the report refuses a record its metrics do not list)
                    row["record"] = record_ref(
                        ctx.out, self.record(part, s, name, r, table, mpc, drawn, ctx)
                    )
                    append_jsonl(jsonl, row)
                    done[row["id"]] = row
                    computed += 1
                    ctx.log(
                        "%s/%s/%s: %s",
                        part,
                        s,
                        name,
                        Metrics.from_json(row["summary"]).verdict_line,
                    )
        cells = [done[ids[k]] for k in ids]
        return CrowdCells(cells, computed)

    def figures(
        self,
        prep: Prepared[CrowdData, CrowdModel | None, CrowdCalibration],
        results: CrowdCells,
        ctx: Context,
    ) -> None:
        pass  # the table is the result; each cell's runs are drawn by record()

    def report(
        self,
        prep: Prepared[CrowdData, CrowdModel | None, CrowdCalibration],
        results: CrowdCells,
        wall_s: float,
    ) -> Report:
        cfg, cal = self.config, prep.calibration
        cells = results.cells
        paired = paired_cells(cfg, cells)
        doc = {
            "study": "crowds",
            "predictor": prep.predictor_info,
            "tables": {s: table_summary(t) for s, t in cal.tables.items()},
            "table_dicts": {s: t.to_dict() for s, t in cal.tables.items()},
            "calibration": cal.sources,
            "cells": [
                {k: v for k, v in c.items() if k not in ("per_run", "record")} for c in cells
            ],
            # {slug: digest} of every cell's record, those read back from cells.jsonl too
            "records": {
                Path(c["record"]["file"]).stem: c["record"]["digest"]
                for c in cells
                if c.get("record")
            },
            "paired": paired,
            "cells_computed_this_run": results.computed,
        }
        # the rows (as cells.jsonl keeps them) become the schema's cells with the one
        # conversion older files go through
        doc = upgrade(doc, "the crowds study's cells")
        text = markdown(cfg, cells, paired, cal, wall_s, prep.predictor_info, results.computed)
        return Report(doc, {"table.md": text})


#: the config fields that only the at-scale runs read
SCALE_FIELDS = ("episodes", "seed", "min_distance", "max_reach")


def cell_fields(
    cfg: CrowdsConfig, part: str, model: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The config fields a cell of ``part`` depends on (its key in ``cells.jsonl``): the
    protocol runs do not change with the at-scale fields, so a rerun with another
    number of at-scale runs keeps them. An LSTM's cells are keyed by ``model``, its
    checkpoint's identity (the checkpoint's name, which hashes its training config and
    windows, and its parameters' SHA-256), not by the folder it was trained from, so a
    retrained model gives new ids."""
    d = cfg.to_dict()
    d.pop("scale_scenes")  # which scenes run at scale does not change a scene's cells
    d.pop("ethucy")  # a folder's name: the model's identity below holds its content
    d.pop("lstm")  # the training settings: the same
    if cfg.trains:
        if model is None:
            raise ValueError(
                f"the cells of predictor {cfg.predictor!r} are keyed by its checkpoint: pass "
                "its identity (the predictor info's 'identity')."
            )
        d["model"] = model
    if d["predictor"] == "trajectron++":
        del d["predictor"]  # the default: cells from before the option keep their ids
    elif d["predictor"] == "cv":
        d["history"] = FORECAST_HISTORY  # its forecasts see every observation
    if not d["screen_agents"]:
        del d["screen_agents"]  # the runs before the option planned among every pedestrian
    if d["robot"] == "bicycle":
        del d["robot"]  # the default: the runs before the option drove the bicycle
    for k, default in (("online_infinite_speed", None), ("online_clip", False)):
        if d[k] == default:
            del d[k]  # the defaults: the cells before the options keep their ids
    if part == "protocol":
        for k in SCALE_FIELDS:
            d.pop(k)
    return d


#: the robot's settings a cell records
ROBOT_FIELDS = ("dt", "eps", "v_min", "v_max", "phi_max", "a_max", "box", "r_goal")


def table_summary(table: RegionTable) -> dict[str, Any]:
    """The table's size and radii per horizon (the mean over t of C[t, κ])."""
    C = np.where(np.isfinite(table.C), table.C, np.nan)
    return {
        "delta": table.delta,
        "T": table.T,
        "H": table.H,
        "K": int(table.K),
        "C_mean_by_horizon": np.nanmean(C, axis=0).round(4).tolist(),
    }


def cell_row(
    part: str,
    scene: str,
    policy: str,
    r: Any,
    pm: dict[str, np.ndarray],
    table: RegionTable,
    tasks: Any,
) -> dict[str, Any]:
    """One cell's row: cpjax's summary (violations with the continuous margin, the
    verdict), the peers' metrics (means and per run) and the per-run vectors."""
    from cpjax.episodes.metrics import summarize

    m = summarize(r, table)
    collided = pm["collision_fraction"] > 0
    finite = np.isfinite(pm["collision_fraction"])
    peers = {
        "collision_fraction_mean": float(np.nanmean(pm["collision_fraction"]))
        if finite.any()
        else None,
        "runs_with_collision": int(collided.sum()),
        "goal_reached": int(pm["reached"].sum()),
        "goal_step_mean": float(pm["goal_step"].mean()),
        "infeasible_fraction_mean": _nanmean(pm["infeasible_fraction"]),
        "miscoverage_mean": _nanmean(pm["miscoverage"]),
    }
    row = {
        "part": part,
        "scene": scene,
        "policy": policy,
        "runs": r.B,
        "wall_s": round(float(r.wall_s), 2),
        "summary": m.to_json(),
        "peers": peers,
        "per_run": {
            "violated": r.violated.tolist(),
            "collided": collided.tolist(),
            "reached": pm["reached"].tolist(),
        },
    }
    if part == "protocol":
        row["protocol_runs"] = [
            {
                "frame": int(t.frame),
                "collision_fraction": _num(pm["collision_fraction"][k]),
                "goal_step": int(pm["goal_step"][k]),
                "reached": bool(pm["reached"][k]),
                "infeasible_fraction": _num(pm["infeasible_fraction"][k]),
                "miscoverage": _num(pm["miscoverage"][k]),
                "violated": bool(r.violated[k]),
                "min_margin": _num(np.min(r.margin_cont[k])),
            }
            for k, t in enumerate(tasks)
        ]
    return row


def _params_sha256(checkpoint: Any) -> str:
    """The SHA-256 of the parameters a checkpoint folder holds, as its predictor.json
    records it (:func:`cpjax.predictors.checkpoint.save`)."""
    from cpjax.io import read_json

    return str(read_json(checkpoint / "predictor.json")["params_sha256"])


def _num(x) -> float | None:
    x = float(x)
    return None if not np.isfinite(x) else round(x, 4)


def _nanmean(a) -> float | None:
    a = np.asarray(a, np.float64)
    return float(np.nanmean(a)) if np.isfinite(a).any() else None


def paired_cells(cfg: CrowdsConfig, cells: list[dict[str, Any]]) -> dict[str, Any]:
    """Per part and scene, each policy against the config's first on the same runs."""
    ref = cfg.policies[0]
    by = {(c["part"], c["scene"], c["policy"]): c for c in cells}
    out = {}
    for (part, scene, name), c in by.items():
        if name == ref:
            continue
        base = by[part, scene, ref]
        out[f"{part}/{scene}/{name}"] = paired_runs(base["per_run"], c["per_run"])
    return out


def markdown(
    cfg: CrowdsConfig,
    cells: list[dict[str, Any]],
    paired: dict[str, Any],
    cal: CrowdCalibration,
    wall_s: float,
    predictor_info: dict[str, Any] | None = None,
    computed: int | None = None,
) -> str:
    """The study's table.md: the nine protocol runs, then the at-scale cells
    (``computed``: how many cells this run computed; the others were read back)."""
    from cpjax.episodes.metrics import Metrics, fmt_rate

    p = cfg.protocol
    lines = [
        f"# A robot among real crowds (ETH/UCY, {PREDICTOR_WORDS[cfg.predictor]})",
        "",
        *_training_lines(cfg, predictor_info or {}, cal),
        f"cpjax's SQP ({cfg.solver}) on the {_robot_words(cfg)}, Δ = {p.dt} s, "
        f"horizon {p.horizon}, ε = {p.collision_distance:.4f} m "
        f"(robot {p.robot_radius} m + pedestrian {p.ped_radius:.4f} m); missions of "
        f"T = {cfg.T} steps after the {p.warmup}-step warm-up; δ = {cfg.delta} over T "
        "(Bonferroni, δ̄ = δ/T). Each scene's table is calibrated on the other scenes' "
        "runs (leave one scene out): "
        + "; ".join(
            f"{s}: {', '.join(f'{c} {n}' for c, n in src.items())} runs"
            for s, src in cal.sources.items()
        )
        + f". Wall time {wall_s:.0f} s"
        + _read_back_words(cells, computed)
        + "."
        + _settings_words(cfg),
        "",
        "## The peers' protocol runs",
        "",
        "Peers' metrics over the steps from the end of the warm-up to the goal: collision "
        "fraction (centre distance < ε), goal step on the 100-step clock (100: not "
        "reached), infeasible fraction (failed solves or plans that needed region slack), "
        "miscoverage (scored cells outside the radius planned with). cpjax's: a violation "
        "is c < 0 at some instant with the continuous margin; min margin in m.",
        "",
        "| scene | start | policy | collision fraction | goal step | infeasible fraction "
        "| miscoverage | violated | min margin |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c in cells:
        if c["part"] != "protocol":
            continue
        for run in c["protocol_runs"]:
            lines.append(
                f"| {c['scene']} | {run['frame'] - p.warmup} | {c['policy']} | "
                f"{_fmt(run['collision_fraction'])} | {run['goal_step']} | "
                f"{_fmt(run['infeasible_fraction'])} | {_fmt(run['miscoverage'])} | "
                f"{'yes' if run['violated'] else 'no'} | {_fmt(run['min_margin'], 2)} |"
            )
    scale = [c for c in cells if c["part"] == "scale"]
    if scale:
        lines += [
            "",
            f"## At scale: {cfg.episodes} random runs per scene (seed {cfg.seed})",
            "",
            "| scene | policy | violations (95 % CI) | verdict | runs with a collision | "
            "mean collision fraction | goal reached | mean infeasible fraction | mean "
            "miscoverage | wall s |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for c in scale:
            m, pe = Metrics.from_json(c["summary"]), c["peers"]
            lines.append(
                f"| {c['scene']} | {c['policy']} | {fmt_rate(m.violations)} | "
                f"{m.verdict.text} | {pe['runs_with_collision']}/{c['runs']} | "
                f"{_fmt(pe['collision_fraction_mean'])} | {pe['goal_reached']}/{c['runs']} | "
                f"{_fmt(pe['infeasible_fraction_mean'])} | {_fmt(pe['miscoverage_mean'])} | "
                f"{c['wall_s']:.0f} |"
            )
    if paired:
        lines += [
            "",
            f"Paired against {cfg.policies[0]} on the same runs (exact two-sided sign tests, "
            "ties out): runs only the policy / only the reference violated, collided, "
            "reached the goal (p).",
            "",
            "| cell | violated | collided | reached |",
            "|---|---|---|---|",
        ]
        for key, pr in paired.items():
            cols = [
                f"{pr[k]['only_policy']} / {pr[k]['only_reference']} ({pr[k]['p_value']:.2g})"
                for k in ("violated", "collided", "reached")
            ]
            lines.append(f"| {key} | " + " | ".join(cols) + " |")
    lines += [
        "",
        "## Verdicts",
        "",
        "| cell | runs | violations (95 % CI) | verdict | reasons |",
        "|---|---|---|---|---|",
    ]
    for c in cells:
        m = Metrics.from_json(c["summary"])
        reasons = "; ".join(m.verdict.reasons) or "—"
        lines.append(
            f"| {c['part']}/{c['scene']}/{c['policy']} | {c['runs']} | "
            f"{fmt_rate(m.violations)} | {m.verdict.text} | {reasons} |"
        )
    lines.append("")
    return "\n".join(lines)


#: the predictor as table.md's title names it
PREDICTOR_WORDS = {
    "trajectron++": "cached Trajectron++ forecasts",
    "cv": "constant velocity",
    "lstm": "cpjax's LSTM",
    "social_lstm": "cpjax's social LSTM",
}


def _training_lines(cfg: CrowdsConfig, info: dict[str, Any], cal: CrowdCalibration) -> list[str]:
    """table.md's paragraph on a trained predictor: its training scenes, its accuracy on
    their val windows against constant velocity, and the tables' radii per horizon."""
    if not cfg.trains or "val_accuracy" not in info:
        return []
    acc, w = info["val_accuracy"], info["windows"]
    m, cv = acc["model"], acc["constant_velocity"]
    log = info.get("train_log", {})
    radii = "; ".join(
        f"{s}: " + ", ".join(f"{c:.2f}" for c in table_summary(t)["C_mean_by_horizon"])
        for s, t in cal.tables.items()
    )
    return [
        f"The {cfg.predictor} is trained on the ETH/UCY scenes "
        f"{', '.join(info['training_scenes'])} (none of the study's scenes or calibration "
        f"scenes: calibration and test scenes are never training scenes), "
        f"{w['train']} train windows of {w['obs']} + {w['pred']} steps at {info['dt']} s, "
        f"early stopping on {w['val']} windows of their val parts (best epoch "
        f"{log.get('best_epoch', '?')}); it predicts from the same {w['obs']}-step window "
        f"at every step. On those val windows: ADE {m['ade_m']:.3f} m, FDE "
        f"{m['fde_m']:.3f} m (constant velocity {cv['ade_m']:.3f} / {cv['fde_m']:.3f} m). "
        f"The tables' radii per horizon κ = 1..{cfg.H} (mean over t, m): {radii}.",
        "",
    ]


def _read_back_words(cells: list[dict[str, Any]], computed: int | None) -> str:
    """Where cells were read back from an earlier run, what their runs took then."""
    if computed is None or computed >= len(cells):
        return ""
    cell_s = sum(float(c.get("wall_s") or 0.0) for c in cells)
    return (
        f" ({len(cells) - computed} of {len(cells)} cells read back from an earlier run; "
        f"the cells' own runs took {cell_s:.0f} s)"
    )


def _settings_words(cfg: CrowdsConfig) -> str:
    """The header's words for the goal cost and the online policies' settings where
    they are not the defaults (nothing otherwise: the tables before them read as
    they did)."""
    words = []
    if cfg.mpc.w_goal_path:
        words.append(
            f"The goal cost prices every position of the plan ({cfg.mpc.w_goal_path:g} × "
            f"Σ_(k<{cfg.H}) ‖p_k − g‖² beside {cfg.mpc.w_goal:g} × ‖p_{cfg.H} − g‖²)."
        )
    online = [n for n in cfg.policies if n in ("aci", "egocentric", "controller")]
    if online and (cfg.online_delta is not None or cfg.online_window is not None):
        level = "δ̄" if cfg.online_delta is None else f"{cfg.online_delta:g}"
        window = "all calibration scores" if cfg.online_window is None else cfg.online_window
        w = (
            f"The online policies target {level} per region over windows of {window} "
            f"scores (γ = {cfg.aci_gamma:g}, the controller's η = {cfg.controller_eta:g})"
        )
        if cfg.online_infinite_speed is not None:
            w += f"; an infinite quantile is replaced by {cfg.online_infinite_speed:g} m/s · κΔ"
        if cfg.online_clip:
            w += "; their levels are clipped to [0, 1]"
        words.append(w + ".")
    return "".join(" " + x for x in words)


def _robot_words(cfg: CrowdsConfig) -> str:
    """The robot the table's header describes."""
    p = cfg.protocol
    if cfg.robot == "unicycle":
        return (
            f"peers' unicycle (speed commands in [{p.v_min}, {p.v_max}] m/s, turn rate "
            f"|ω| ≤ {p.w_max} rad/s)"
        )
    return (
        f"bicycle with the protocol's limits (speed in [{p.v_min}, {p.v_max}] m/s, the "
        f"steering that gives |ω| ≤ {p.w_max} rad/s at full speed)"
    )


def _fmt(x, digits: int = 3) -> str:
    return "—" if x is None else f"{x:.{digits}f}"
