"""The ``cpjax`` command line. Heavy modules (jax, flax) are imported inside commands."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn, get_args

from cpjax._version import __version__


class UsageError(Exception):
    """A bad command line (exit code 2)."""


class _Parser(argparse.ArgumentParser):
    """argparse with errors as one ``cpjax: error: ...`` line (exit code 2) instead of the
    usage text; subcommand parsers inherit it."""

    def error(self, message: str) -> NoReturn:
        where = self.prog.removeprefix("cpjax").strip()
        hint = f" (see cpjax {where + ' ' if where else ''}--help)"
        raise UsageError(f"{where + ': ' if where else ''}{message}{hint}")


def _int(text: str, lo: int | None = None) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"want an integer, got {text!r}") from None
    if lo is not None and v < lo:
        raise argparse.ArgumentTypeError(f"must be an integer >= {lo}, got {text}")
    return v


def _positive_int(s: str) -> int:
    return _int(s, 1)


def _nonneg_int(s: str) -> int:
    return _int(s, 0)


def _float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"want a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return v


def _positive_float(text: str) -> float:
    v = _float(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text}")
    return v


def _nonneg_float(text: str) -> float:
    v = _float(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text}")
    return v


def _probability(text: str) -> float:
    v = _float(text)
    if not 0 < v < 1:
        raise argparse.ArgumentTypeError(
            f"delta must lie strictly between 0 and 1 (a failure probability), got {text}"
        )
    return v


def _cmd_data_synthetic(args: argparse.Namespace) -> int:
    from cpjax.sim.synthetic import WalkerConfig, random_walkers

    cfg = WalkerConfig(num_agents=args.agents, num_steps=args.steps, t0=args.t0, dt=args.dt)
    traj = random_walkers(args.num, args.seed, cfg)
    traj.save(args.out)
    print(f"wrote {traj} to {args.out}")
    return 0


def _cmd_data_orca(args: argparse.Namespace) -> int:
    from cpjax.sim.circle_crossing import CircleCrossingConfig, generate_circle_crossing

    cfg = CircleCrossingConfig(num_agents=args.agents, t0=args.t0, T=args.T)
    traj, report = generate_circle_crossing(
        args.num, args.seed, cfg, batch_size=args.batch_size, progress=not args.quiet
    )
    traj.save(args.out)
    r = report.to_dict()
    from cpjax.provenance import provenance, write_json

    side = Path(args.out).with_suffix(".run.json")  # timings live here, not in the data
    prov = provenance(cfg.to_dict(), args.seed, r["wall_time_s"])
    write_json(side, {"report": r, "provenance": prov})
    if args.stats:
        _orca_stats(args, cfg, traj, report)
    print(
        f"wrote {traj} to {args.out}: {r['accepted']} kept of {r['simulated']} simulated "
        f"({r['rejected_goal']} never reached the goal, {r['rejected_smooth']} not smooth) "
        f"in {r['wall_time_s']:.1f} s"
    )
    return 0


def _orca_stats(args: argparse.Namespace, cfg: Any, traj: Any, report: Any) -> None:
    """``cpjax data orca --stats DIR``: the recordings' statistics (DIR/orca_stats.json)
    and their first 20 scenes (DIR/orca_scenes.png)."""
    from cpjax.plots.figures import orca_scenes
    from cpjax.provenance import provenance, write_json
    from cpjax.sim.statistics import scene_statistics

    r = report.to_dict()
    stats = scene_statistics(traj, r, report.goal_time, report.min_dist, cfg.orca.radius)
    conf = {"num": args.num, "config": cfg.to_dict()}
    stats["provenance"] = provenance(conf, args.seed, r["wall_time_s"])
    out = Path(args.stats)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "orca_stats.json", stats)
    orca_scenes(traj, cfg.orca.radius, out / "orca_scenes.png")
    print(
        f"wrote {out / 'orca_stats.json'} and {out / 'orca_scenes.png'}: speed median "
        f"{stats['speed_m_per_s']['percentiles']['p50']:.2f} m/s, min pair distance "
        f"{stats['min_pair_distance_whole_walk_m']['min']:.3f} m, rejected "
        f"{100 * stats['rejected_fraction']:.2f} %"
    )


def _cmd_data_intersection(args: argparse.Namespace) -> int:
    from cpjax.data.recorded import records_from_trajectories, to_trajectories, write_records
    from cpjax.sim.intersection import IntersectionConfig, generate_intersection

    cfg = IntersectionConfig(num_agents=args.agents, duration=args.duration, history=args.history)
    start = time.perf_counter()
    raw, report = generate_intersection(args.num, args.seed, cfg)
    rec = records_from_trajectories(raw)
    if args.records:
        write_records(args.records, rec)
        print(f"wrote the {cfg.rate:g} Hz samples as records to {args.records}")
    traj = to_trajectories(
        rec, args.dt, t_start=0.0, t0=int(round(cfg.history / args.dt)), source="intersection"
    )
    traj.save(args.out)
    print(
        f"wrote {traj} to {args.out} (resampled {cfg.rate:g} Hz -> {1 / args.dt:g} Hz): "
        f"{report['goal_reached'].mean():.1%} of pedestrians reached their goals, min pair "
        f"distance {report['min_dist'].min():.3f} m, {time.perf_counter() - start:.1f} s"
    )
    return 0


def _cmd_data_import(args: argparse.Namespace) -> int:
    from cpjax.data.recorded import read_records, to_trajectories

    rec = read_records(args.path)
    traj = to_trajectories(
        rec,
        args.dt,
        t0=args.t0,
        max_gap=args.max_gap,
        allow_gaps=args.allow_gaps,
        source=str(args.path),
    )
    traj.save(args.out)
    print(f"read {len(rec)} samples from {args.path}; wrote {traj} to {args.out}")
    return 0


def _cmd_data_ethucy(args: argparse.Namespace) -> int:
    from cpjax.data.ethucy import load_benchmark, load_files

    kw = dict(obs=args.obs, pred=args.pred, num_agents=args.agents, dt=args.dt, stride=args.stride)
    if args.benchmark:
        traj = load_benchmark(args.path, args.benchmark, args.split, **kw)
    else:
        traj = load_files([args.path], **kw)
    traj.save(args.out)
    print(f"wrote {traj} to {args.out}")
    return 0


def _check_horizon(args: argparse.Namespace) -> None:
    """--H beyond --T is refused (it used to be cut to T without a word)."""
    if args.H is not None and args.H > args.T:
        raise UsageError(
            f"--H {args.H} exceeds --T {args.T}: the planner looks at most T steps ahead, so "
            "a horizon beyond the mission is never used; pass --H <= --T."
        )


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from cpjax.conformal import calibrate, evaluate_coverage
    from cpjax.data import Trajectories
    from cpjax.predictors import load_predictor
    from cpjax.provenance import provenance, write_json

    _check_horizon(args)
    start = time.perf_counter()
    cal = Trajectories.load(args.data)
    predictor = load_predictor(args.predictor, cal.num_agents)
    table = calibrate(predictor, cal, args.delta, args.T, args.H, score=args.score)
    out = {"table": table.to_dict(), "data": str(args.data), "predictor": predictor.config()}
    print(f"calibrated on K={table.K}: p={table.p}, δ̄={table.delta_bar:.6g}")
    print("C[t=0, κ=1..H] =", " ".join(f"{c:.3f}" for c in table.C[0]))
    if args.test:
        report = evaluate_coverage(predictor, table, Trajectories.load(args.test))
        out["coverage"] = report.to_dict()
        print(report.summary())
    if args.out:
        cfg = {k: (str(v) if v is not None else None) for k, v in vars(args).items() if k != "func"}
        out["provenance"] = provenance(cfg, None, time.perf_counter() - start)
        write_json(args.out, out)
        print(f"wrote {args.out}")
    return 0


def _parse_floats(text: str) -> list[float]:
    """Comma-separated finite numbers."""
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError as e:
        raise argparse.ArgumentTypeError(
            f"want comma-separated numbers like 0.05,0.1: {e}"
        ) from None
    bad = [x for x in vals if not math.isfinite(x)]
    if bad:
        raise argparse.ArgumentTypeError(f"want finite numbers, got {bad[0]} in {text!r}")
    return vals


def _floats_n(n: int, what: str):
    """A parser type for exactly ``n`` comma-separated finite numbers (e.g. x,y)."""

    def parse(text: str) -> list[float]:
        vals = _parse_floats(text)
        if len(vals) != n:
            raise argparse.ArgumentTypeError(
                f"want {n} comma-separated numbers ({what}), got {len(vals)}: {text!r}"
            )
        return vals

    return parse


def _parse_deltas(text: str) -> list[float]:
    vals = _parse_floats(text)
    bad = [d for d in vals if not 0 < d < 1]
    if bad:
        raise argparse.ArgumentTypeError(
            f"each delta must lie strictly between 0 and 1, got {bad[0]:g} in {text!r}"
        )
    return vals


def _parse_split(text: str) -> list[int]:
    try:
        sizes = [int(x) for x in text.split(",")]
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"want counts like 2000,2000,500: {e}") from None
    if any(c < 0 for c in sizes):
        raise argparse.ArgumentTypeError(f"counts must be >= 0, got {text!r}")
    return sizes


def _parse_horizons(text: str) -> list[int]:
    try:
        hs = [int(x) for x in text.split(",")]
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"want horizons like 5,10,20: {e}") from None
    if any(h < 1 for h in hs):
        raise argparse.ArgumentTypeError(f"each horizon H must be >= 1, got {text!r}")
    return hs


#: beside a checkpoint's files: the run that wrote it (its wall time, machine, commit)
RUN_SIDECAR = "run.json"


def _cmd_train(args: argparse.Namespace) -> int:
    from cpjax.data import Trajectories
    from cpjax.predictors.checkpoint import save
    from cpjax.predictors.train import TrainConfig, train

    tcfg = TrainConfig(epochs=args.epochs, lr=args.lr, seed=args.seed, batch_size=args.batch_size)
    data = Trajectories.load(args.data)
    if args.split:
        data = data.split(args.split, seed=args.split_seed)[0]
    pred, log = train(data, args.model, config=tcfg, progress=not args.quiet)
    extra = {
        "train_log": log.to_dict(timings=False),  # the same training, the same bytes
        "train_config": tcfg.to_dict(),
        "data": str(args.data),
        "split": args.split,
        "split_seed": args.split_seed,
        "num_train_recordings": len(data),
    }
    save(pred, args.out, extra)
    from cpjax.provenance import provenance, write_json

    # timings live in a sidecar, not in the checkpoint (docs/reliability.md)
    side = Path(args.out) / RUN_SIDECAR
    conf = {k: v for k, v in vars(args).items() if k != "func"}
    write_json(side, {"provenance": provenance(conf, args.seed, log.wall_time_s)})
    print(
        f"trained {args.model} on {len(data)} recordings: best validation loss "
        f"{log.best_val_loss:.4f} at epoch {log.best_epoch} ({log.wall_time_s:.0f} s); "
        f"wrote {args.out}"
    )
    return 0


PLANNER_HELP = (
    "the planner: sqp (default), ipopt, sampling, cbf, or module:object (your own: a "
    "planner, a class taking the study's MPCConfig, or a function of the step)"
)


def _run_study(study, args: argparse.Namespace) -> int:
    """Run ``study`` into the command's results folder (main() holds its lock already)
    on the command's executor, and print its table."""
    out = _default_out(args)
    with _executor(args) as executor:
        doc = study.run(out, args.cache, progress=not args.quiet, lock=False, executor=executor)
    print((Path(out) / "table.md").read_text())
    print(f"wrote {out}/ in {doc['provenance']['wall_time_s']:.0f} s")
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    import dataclasses

    from cpjax.studies import Scenario1Config, Scenario1Study, Scenario2Config, Scenario2Study

    if args.scenario == "crowds":
        return _reproduce_crowds(args)
    if args.ethucy is not None:
        raise UsageError(
            f"--ethucy is an option of the crowds study (its LSTMs' training scenes); "
            f"{args.scenario} takes none (the ETH/UCY studies read their folder from --data)."
        )
    if args.scenario in BASED_STUDIES:
        return _reproduce_based(args)
    if args.scenario in CALIBRATION_STUDIES:
        return _reproduce_calibration(args)
    if args.scenario == "scenario2-planners":
        return _reproduce_scenario2_planners(args)
    if args.scenario == "dense-crowds":
        return _reproduce_dense_crowds(args)
    if args.data or args.episodes is not None:
        raise UsageError(
            f"--data and --episodes are not options of {args.scenario}: --data is for the "
            "crowds, regions and ethucy studies, --episodes for the crowds study."
        )
    if args.scenario == "scenario2":
        if args.planner:
            raise UsageError("--planner is for scenario1 and the sweep (scenario 2 runs the SQP).")
        study: type[Scenario1Study] | type[Scenario2Study] = Scenario2Study
        if args.config:
            cfg = _config_file(Scenario2Config, args)
        else:
            cfg = Scenario2Config.quick() if args.quick else Scenario2Config()
        over = {"recordings_path": args.recordings, "solver": args.solver}
    else:
        study = Scenario1Study
        if args.config:
            cfg = _config_file(Scenario1Config, args)
            if args.test_episodes:
                cfg = Scenario1Config.with_test_episodes(cfg, args.test_episodes)
        else:
            cfg = Scenario1Config.make(args.quick, args.test_episodes)
        over = {"predictor": args.predictor, "solver": args.solver, "planner": _planner(args)}
    cfg = dataclasses.replace(cfg, **{k: v for k, v in over.items() if v})
    return _run_study(study(cfg), args)


#: the studies on scenario 1's episodes that ``cpjax reproduce`` runs beside the two
#: scenarios and the crowds: their config's ``base`` is a Scenario1Config and they take
#: ``test_episodes``; whether ``cpjax report`` reads their folders
BASED_STUDIES = {
    "shift": ("ShiftConfig", "ShiftStudy", True),
    "adaptive": ("AdaptiveConfig", "AdaptiveStudy", True),
    "planners": ("PlannersConfig", "PlannersStudy", False),
}


def _reproduce_based(args: argparse.Namespace) -> int:
    """``cpjax reproduce shift|adaptive|planners``: the study on scenario 1's episodes
    (:data:`BASED_STUDIES`), its config from ``--config`` or the full / ``--quick`` one,
    with ``--predictor`` (its base's) and ``--test-episodes``."""
    import dataclasses

    from cpjax import studies

    for flag in ("planner", "data", "recordings", "solver"):
        if getattr(args, flag):
            raise UsageError(f"--{flag} is not an option of the {args.scenario} study.")
    if args.episodes is not None:
        raise UsageError("--episodes is for the crowds study (use --test-episodes).")
    cfg_name, study_name, _ = BASED_STUDIES[args.scenario]
    config_cls, study_cls = getattr(studies, cfg_name), getattr(studies, study_name)
    if args.config:
        cfg = _config_file(config_cls, args)
    else:
        cfg = config_cls.quick() if args.quick else config_cls()
    if args.predictor:
        cfg = dataclasses.replace(cfg, base=dataclasses.replace(cfg.base, predictor=args.predictor))
    if args.test_episodes:
        cfg = dataclasses.replace(cfg, test_episodes=args.test_episodes)
    return _run_study(study_cls(cfg), args)


#: the studies that calibrate and measure coverage and plan no robot (no episodes: their
#: metrics.json has no cells), with the options of theirs: flag → the config field it
#: sets (regions: --predictor and --data, the ETH/UCY folder that adds its shifted
#: setting; ethucy: --data, the ETH/UCY folder it requires)
CALIBRATION_STUDIES = {
    "regions": ("RegionsConfig", "RegionsStudy", {"predictor": "predictor", "data": "ethucy"}),
    "coverage": ("CoverageConfig", "CoverageStudy", {}),
    "ethucy": ("EthucyConfig", "EthucyStudy", {"data": "data"}),
}


def _reproduce_calibration(args: argparse.Namespace) -> int:
    """``cpjax reproduce regions|coverage|ethucy``: a study of :data:`CALIBRATION_STUDIES`,
    its config from ``--config`` or the full / ``--quick`` one, with its options; ethucy
    needs the ETH/UCY folder (``--data`` or the config file's ``data``)."""
    import dataclasses

    from cpjax import studies

    cfg_name, study_name, options = CALIBRATION_STUDIES[args.scenario]
    flags = ["planner", "solver", "test_episodes", "episodes", "recordings", "workers", "scheduler"]
    for flag in flags + [f for f in ("predictor", "data") if f not in options]:
        if getattr(args, flag) is not None:
            raise UsageError(
                f"--{flag.replace('_', '-')} is not an option of the {args.scenario} study "
                "(it plans no robot)."
            )
    config_cls, study_cls = getattr(studies, cfg_name), getattr(studies, study_name)
    if args.config:
        cfg = _config_file(config_cls, args)
    else:
        cfg = config_cls.quick() if args.quick else config_cls()
    over = {field: getattr(args, flag) for flag, field in options.items()}
    cfg = dataclasses.replace(cfg, **{k: v for k, v in over.items() if v is not None})
    if args.scenario == "ethucy" and not cfg.data:
        raise UsageError(
            "the ethucy study reads the ETH/UCY folder: pass --data PATH (the folder with "
            "splits.json; `cpjax data ethucy` writes one)."
        )
    return _run_study(study_cls(cfg), args)


def _reproduce_scenario2_planners(args: argparse.Namespace) -> int:
    """``cpjax reproduce scenario2-planners``: the converged SQP against the fast planner
    on scenario 2's episodes (:mod:`cpjax.studies.scenario2_planners`), its config from
    ``--config`` or the full / ``--quick`` one, with scenario 2's ``--recordings`` and
    ``--solver``."""
    import dataclasses

    from cpjax.studies.config import Scenario2PlannersConfig
    from cpjax.studies.scenario2_planners import Scenario2PlannersStudy

    for flag in ("planner", "predictor", "data", "test_episodes", "episodes"):
        if getattr(args, flag) is not None:
            raise UsageError(
                f"--{flag.replace('_', '-')} is not an option of the scenario2-planners study "
                "(it runs scenario 2's LSTM and its two SQPs)."
            )
    if args.config:
        cfg = _config_file(Scenario2PlannersConfig, args)
    else:
        cfg = Scenario2PlannersConfig.quick() if args.quick else Scenario2PlannersConfig()
    over = {"recordings_path": args.recordings, "solver": args.solver}
    base = dataclasses.replace(cfg.base, **{k: v for k, v in over.items() if v is not None})
    return _run_study(Scenario2PlannersStudy(dataclasses.replace(cfg, base=base)), args)


def _reproduce_dense_crowds(args: argparse.Namespace) -> int:
    """``cpjax reproduce dense-crowds``: scenario 1's closed loop among more pedestrians
    (:mod:`cpjax.studies.dense_crowds`), its config from ``--config`` or the full /
    ``--quick`` one, with ``--test-episodes`` (per density) and ``--solver``."""
    import dataclasses

    from cpjax.studies.config import DenseCrowdsConfig
    from cpjax.studies.dense_crowds import DenseCrowdsStudy

    for flag in ("planner", "predictor", "data", "recordings", "episodes"):
        if getattr(args, flag) is not None:
            hint = " (use --test-episodes)" if flag == "episodes" else ""
            raise UsageError(
                f"--{flag} is not an option of the dense-crowds study (it runs constant "
                f"velocity and the studies' SQP){hint}."
            )
    if args.config:
        cfg = _config_file(DenseCrowdsConfig, args)
    else:
        cfg = DenseCrowdsConfig.quick() if args.quick else DenseCrowdsConfig()
    over = {"episodes": args.test_episodes, "solver": args.solver}
    cfg = dataclasses.replace(cfg, **{k: v for k, v in over.items() if v is not None})
    return _run_study(DenseCrowdsStudy(cfg), args)


def _reproduce_crowds(args: argparse.Namespace) -> int:
    """``cpjax reproduce crowds --data FOLDER``: the peers' protocol runs and the runs at
    scale on the cached forecasts in FOLDER (:mod:`cpjax.studies.crowds`)."""
    import dataclasses

    from cpjax.studies.config import CrowdsConfig
    from cpjax.studies.crowds import CrowdsStudy

    for flag in ("planner", "test_episodes", "recordings"):
        if getattr(args, flag):
            raise UsageError(f"--{flag.replace('_', '-')} is not an option of the crowds study.")
    if args.config:
        cfg = _config_file(CrowdsConfig, args)
    else:
        cfg = CrowdsConfig.quick() if args.quick else CrowdsConfig()
    over = {
        "forecasts": args.data,
        "solver": args.solver,
        "episodes": args.episodes,
        "predictor": args.predictor,
        "ethucy": args.ethucy,
    }
    over = {k: v for k, v in over.items() if v is not None}
    if over.get("predictor", cfg.predictor) in ("lstm", "social_lstm"):
        if not over.get("ethucy", cfg.ethucy):
            raise UsageError(
                f"--predictor {over.get('predictor', cfg.predictor)} trains on the raw ETH/UCY "
                "scenes that are none of the crowd scenes: pass --ethucy PATH (the ETH/UCY "
                "folder with splits.json)."
            )
    cfg = dataclasses.replace(cfg, **over)
    if not cfg.forecasts:
        raise UsageError(
            "the crowds study reads the cached Trajectron++ forecasts: pass --data "
            "PATH/trajectronpp_forecasts (the folder of eth.npz, hotel.npz, zara1.npz)."
        )
    return _run_study(CrowdsStudy(cfg), args)


def _planner(args: argparse.Namespace):
    """``--planner NAME`` as the study's PlannerConfig (None: the config's own)."""
    if not args.planner:
        return None
    from cpjax.studies.config import PlannerConfig

    return PlannerConfig(args.planner)


def _executor(args: argparse.Namespace):
    """``--workers N`` (a local Dask cluster) or ``--scheduler ADDRESS`` (a running one):
    the executor the study's episodes run on, closed at the end; else the config's
    local processes."""
    if args.workers is None and args.scheduler is None:
        return contextlib.nullcontext(None)
    if args.workers is not None and args.scheduler is not None:
        raise UsageError("--workers starts a local cluster, --scheduler joins one: give one.")
    from cpjax.episodes.executors import dask_executor

    return dask_executor(workers=args.workers, scheduler=args.scheduler)


def _config_file(cls, args: argparse.Namespace):
    """The study config a ``--config FILE.toml`` describes (not with ``--quick``)."""
    from cpjax import configfile

    if getattr(args, "quick", False):
        raise ValueError("--config and --quick both choose the study's config; give one.")
    return configfile.load(cls, args.config)


def _cmd_sweep(args: argparse.Namespace) -> int:
    import dataclasses

    from cpjax.studies import Scenario1Config, SweepConfig, SweepStudy

    if args.config:
        sweep = _config_file(SweepConfig, args)
        cfg = sweep.scenario
        if args.test_episodes:
            cfg = Scenario1Config.with_test_episodes(cfg, args.test_episodes)
    else:
        sweep = SweepConfig.quick() if args.quick else SweepConfig()
        cfg = Scenario1Config.make(args.quick, args.test_episodes)
    if args.predictor:
        cfg = dataclasses.replace(cfg, predictor=args.predictor)
    if args.planner:
        cfg = dataclasses.replace(cfg, planner=_planner(args))
    grid = {"deltas": args.deltas, "horizons": args.horizons}
    sweep = dataclasses.replace(sweep, scenario=cfg, **{k: tuple(v) for k, v in grid.items() if v})
    out = _default_out(args)
    # main() holds the lock on the results folder already
    with _executor(args) as executor:
        SweepStudy(sweep).run(
            out, args.cache, progress=not args.quiet, lock=False, executor=executor
        )
    print((Path(out) / "scenario1_delta_H.md").read_text())
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    import dataclasses

    from cpjax.studies.config import EvaluateConfig
    from cpjax.studies.evaluate import EvaluateStudy, summary_lines

    _check_horizon(args)
    mpc = dataclasses.replace(EvaluateConfig().mpc, eps=args.eps, slack=args.slack, rho=args.rho)
    given = ("predictor", "delta", "solver", "processes", "cal", "test", "T", "H")
    cfg = EvaluateConfig(
        mpc=mpc, modes=tuple(args.modes), x0=tuple(args.x0), goal=tuple(args.goal),
        **{k: getattr(args, k) for k in given},
    )  # fmt: skip
    # main() holds the lock on the --out file already
    doc = EvaluateStudy(cfg).run(args.out, progress=not args.quiet, lock=False)
    print("\n".join(summary_lines(doc)))
    if args.out:
        print(f"wrote {args.out}")
    return 0


def _cmd_upgrade_results(args: argparse.Namespace) -> int:
    from cpjax.results.schema import upgrade_folder

    for folder in args.results_dirs:
        print(f"wrote {upgrade_folder(folder)}")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from cpjax.report.html import write_report

    path = write_report(args.results_dir, args.out, embed=args.embed)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
    if args.screenshot:
        from cpjax.report.browser import check_page

        page = check_page(path, args.screenshot, width=args.width, height=args.height)
        if page.errors:
            raise RuntimeError(f"{path} logged errors in Chromium: {page.errors}")
        from cpjax.report.stamp import metrics_digest, stamp_screenshot

        if (Path(args.results_dir) / "metrics.json").exists():  # the numbers it shows
            stamp_screenshot(args.screenshot, metrics_digest(args.results_dir))
        print(f"wrote {args.screenshot} (the page loaded in Chromium without errors)")
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from cpjax.studies.replay import replay

    r = replay(
        args.results_dir,
        args.cell,
        args.episode,
        png=args.out,
        gif=args.gif,
        cache_dir=args.cache,
        progress=not args.quiet,
    )
    from cpjax.episodes.metrics import Metrics

    m = Metrics.from_json(r.row["metrics"])
    print(
        f"cell {r.row['cell_id']} (delta={r.row['delta']}, H={r.row['H']}, "
        f"mode={r.row['mode']}): {m.verdict.text}; episode {r.episode}"
    )
    if r.recomputed:
        print("its per-episode file was missing: the cell was recomputed (and saved)")
    for f in r.files:
        print(f"wrote {f}")
    return 0


def _report_after_run(args: argparse.Namespace) -> None:
    """``reproduce`` / ``sweep``: the report of the results just written (not for a
    study ``cpjax report`` does not read: the planner comparison)."""
    from cpjax.report.html import write_report

    if getattr(args, "scenario", None) in BASED_STUDIES and not BASED_STUDIES[args.scenario][2]:
        print(f"(no report page for the {args.scenario} study: see its table.md)")
        return
    print(f"wrote {write_report(_default_out(args))}")


def _add_executor_args(p: argparse.ArgumentParser) -> None:
    """--workers / --scheduler: where a study's episodes run (:func:`_executor`)."""
    p.add_argument(
        "--workers",
        type=_positive_int,
        default=None,
        help="run the episodes on a local Dask cluster of N worker processes",
    )
    p.add_argument(
        "--scheduler", default=None, help="or on a running Dask cluster (tcp://HOST:8786)"
    )


def build_parser() -> argparse.ArgumentParser:
    """The ``cpjax`` command line: one ``add_<command>_parser`` per command (their defaults
    come from the config dataclasses: cheap modules, no training, no solver)."""
    p = _Parser(
        prog="cpjax",
        description="Safe planning among moving agents with conformal prediction (JAX).",
    )
    p.add_argument("--version", action="version", version=f"cpjax {__version__}")
    p.add_argument("--debug", action="store_true", help="show the Python traceback of an error")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    add_data_parser(sub)
    add_calibrate_parser(sub)
    add_train_parser(sub)
    add_reproduce_parser(sub)
    add_sweep_parser(sub)
    add_replay_parser(sub)
    add_report_parser(sub)
    add_evaluate_parser(sub)
    add_upgrade_results_parser(sub)
    return p


def add_data_parser(sub: argparse._SubParsersAction) -> None:
    """The ``data`` command's arguments."""
    data = sub.add_parser("data", help="generate or convert trajectory data")
    dsub = data.add_subparsers(dest="source", metavar="SOURCE", required=True)
    syn = dsub.add_parser("synthetic", help="random walkers (no interaction), for testing")
    syn.add_argument("--num", type=_positive_int, default=1000)
    syn.add_argument("--seed", type=_nonneg_int, default=0)
    syn.add_argument("--agents", type=_positive_int, default=3)
    syn.add_argument("--steps", type=_positive_int, default=41)
    syn.add_argument("--t0", type=_nonneg_int, default=20)
    syn.add_argument("--dt", type=_positive_float, default=0.125)
    syn.add_argument("--out", required=True, help="output .npz path")
    syn.set_defaults(func=_cmd_data_synthetic)

    orca = dsub.add_parser("orca", help="scenario 1: ORCA circle-crossing pedestrians")
    orca.add_argument("--num", type=_positive_int, default=4500, help="recordings to keep")
    orca.add_argument("--seed", type=_nonneg_int, default=0)
    orca.add_argument("--agents", type=_positive_int, default=3)
    orca.add_argument("--t0", type=_nonneg_int, default=20, help="history samples before t = 0")
    orca.add_argument("--T", type=_positive_int, default=20, help="mission steps")
    orca.add_argument("--batch-size", type=_positive_int, default=1024)
    orca.add_argument("--quiet", action="store_true", help="no progress bar")
    orca.add_argument("--out", required=True, help="output .npz path")
    orca.add_argument(
        "--stats",
        default=None,
        metavar="DIR",
        help="also write the recordings' statistics (DIR/orca_stats.json: speeds, path "
        "lengths, closest distances, rejections) and 20 scenes (DIR/orca_scenes.png)",
    )
    orca.set_defaults(func=_cmd_data_orca)

    inter = dsub.add_parser("intersection", help="scenario 2: pedestrians at an intersection")
    inter.add_argument("--num", type=_positive_int, default=2600)
    inter.add_argument("--seed", type=_nonneg_int, default=0)
    inter.add_argument("--agents", type=_positive_int, default=4)
    inter.add_argument("--duration", type=_positive_float, default=35.0, help="s, with history")
    inter.add_argument("--history", type=_nonneg_float, default=5.0, help="s before the mission")
    inter.add_argument("--dt", type=_positive_float, default=0.5, help="output step (MPC rate), s")
    inter.add_argument("--records", default=None, help="also write the 20 Hz samples (CSV/npz)")
    inter.add_argument("--out", required=True, help="output .npz path")
    inter.set_defaults(func=_cmd_data_intersection)

    imp = dsub.add_parser("import", help="recorded trajectories (CSV/npz: agent_id,time,x,y)")
    imp.add_argument("path", help="recording file (see cpjax.data.recorded)")
    imp.add_argument("--dt", type=_positive_float, required=True, help="output step, s")
    imp.add_argument("--t0", type=_nonneg_int, default=0, help="index of mission step 0")
    imp.add_argument("--max-gap", type=_positive_float, default=None, help="s (default 2.5 dt)")
    imp.add_argument("--allow-gaps", action="store_true", help="mark long gaps missing")
    imp.add_argument("--out", required=True, help="output .npz path")
    imp.set_defaults(func=_cmd_data_import)

    eth = dsub.add_parser("ethucy", help="ETH/UCY pedestrians (frame ped x y text files)")
    eth.add_argument("path", help="the ETH/UCY folder (with splits.json), or one scene file")
    eth.add_argument("--benchmark", choices=["eth", "hotel", "univ", "zara1", "zara2"])
    eth.add_argument("--split", choices=["train", "val", "test"], default="test")
    eth.add_argument("--obs", type=_positive_int, default=8)
    eth.add_argument("--pred", type=_positive_int, default=12)
    eth.add_argument("--agents", type=_positive_int, default=3)
    eth.add_argument("--dt", type=_positive_float, default=0.4, help="resample to this step (s)")
    eth.add_argument("--stride", type=_positive_int, default=1)
    eth.add_argument("--out", required=True, help="output .npz path")
    eth.set_defaults(func=_cmd_data_ethucy)


def add_calibrate_parser(sub: argparse._SubParsersAction) -> None:
    """The ``calibrate`` command's arguments."""
    cal = sub.add_parser("calibrate", help="conformal region table C[t, κ] from a cal set")
    cal.add_argument("--data", required=True, help="calibration recordings (.npz)")
    cal.add_argument("--test", help="optional test recordings (.npz) to report coverage")
    cal.add_argument(
        "--predictor", default="cv", help="cv (constant velocity) or a checkpoint directory"
    )
    cal.add_argument("--delta", type=_probability, default=0.05, help="failure probability δ")
    cal.add_argument("--T", type=_positive_int, default=20, help="mission length T")
    cal.add_argument("--H", type=_positive_int, default=None, help="horizon H (default T)")
    cal.add_argument("--score", choices=["max", "joint"], default="max")
    cal.add_argument("--out", help="write the table (and coverage) as JSON")
    cal.set_defaults(func=_cmd_calibrate)


def add_train_parser(sub: argparse._SubParsersAction) -> None:
    """The ``train`` command's arguments."""
    from cpjax.predictors.config import TrainConfig

    train_defaults = TrainConfig()
    tr = sub.add_parser("train", help="train an LSTM or social LSTM predictor")
    tr.add_argument("--data", required=True, help="recordings (.npz)")
    tr.add_argument("--model", choices=["lstm", "social_lstm"], default="lstm")
    tr.add_argument("--out", required=True, help="checkpoint directory to write")
    tr.add_argument(
        "--split",
        type=_parse_split,
        default=None,
        help="train on the first part of a seeded split, e.g. 2000,2000,500",
    )
    tr.add_argument("--split-seed", type=_nonneg_int, default=0)
    tr.add_argument("--epochs", type=_positive_int, default=train_defaults.epochs)
    tr.add_argument(
        "--lr", type=float, default=train_defaults.lr, help="learning rate (finite, > 0)"
    )
    tr.add_argument("--batch-size", type=_positive_int, default=train_defaults.batch_size)
    tr.add_argument("--seed", type=_nonneg_int, default=train_defaults.seed)
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    tr.set_defaults(func=_cmd_train)


def add_reproduce_parser(sub: argparse._SubParsersAction) -> None:
    """The ``reproduce`` command's arguments."""
    from cpjax.studies.config import Solver

    rep = sub.add_parser("reproduce", help="reproduce a case study of the paper")
    rep.add_argument(
        "scenario",
        choices=[
            "scenario1",
            "scenario2",
            "scenario2-planners",
            "crowds",
            "dense-crowds",
            *BASED_STUDIES,
            *CALIBRATION_STUDIES,
        ],
    )
    rep.add_argument("--quick", action="store_true", help="the reduced run (< 5 minutes)")
    rep.add_argument("--out", default=None, help="results directory (default results/NAME)")
    rep.add_argument("--cache", default="cache", help="cache for data and checkpoints")
    rep.add_argument("--predictor", choices=["cv", "lstm", "social_lstm"], default=None)
    rep.add_argument("--solver", choices=list(get_args(Solver)), default=None)
    rep.add_argument(
        "--test-episodes",
        type=_positive_int,
        default=None,
        help="scenario1: test episodes; shift, adaptive, planners: episodes per cell; "
        "dense-crowds: episodes per density",
    )
    rep.add_argument("--planner", default=None, help=PLANNER_HELP)
    rep.add_argument(
        "--data",
        default=None,
        help="crowds: the folder of the cached Trajectron++ forecasts (eth.npz, hotel.npz, "
        "...); regions: the ETH/UCY folder (with splits.json), adds its shifted setting; "
        "ethucy: the ETH/UCY folder (required)",
    )
    rep.add_argument(
        "--ethucy",
        default=None,
        help="crowds: the ETH/UCY folder (with splits.json) that --predictor lstm or "
        "social_lstm trains on (required with them; only the scenes that are none of the "
        "study's)",
    )
    rep.add_argument(
        "--episodes",
        type=_nonneg_int,
        default=None,
        help="crowds: random runs per scene at scale (0: the protocol runs only)",
    )
    rep.add_argument(
        "--recordings",
        default=None,
        help="scenario2, scenario2-planners: your own CSV/npz recordings (data.recorded)",
    )
    rep.add_argument(
        "--config",
        default=None,
        help="a TOML file of the study's config (e.g. the config.toml a run wrote)",
    )
    rep.add_argument(
        "--no-report", dest="report", action="store_false", help="no report.html at the end"
    )
    _add_executor_args(rep)
    rep.add_argument("--quiet", action="store_true")
    rep.set_defaults(func=_cmd_reproduce)


def add_sweep_parser(sub: argparse._SubParsersAction) -> None:
    """The ``sweep`` command's arguments."""
    from cpjax.studies.config import SweepConfig

    sweep_defaults = SweepConfig()
    sw = sub.add_parser("sweep", help="scenario-1 sweep over δ and H (resumable JSONL)")
    sw.add_argument("--quick", action="store_true", help="the reduced data of --quick")
    sw.add_argument(
        "--deltas",
        type=_parse_deltas,
        default=None,
        help=f"default: {','.join(map(str, sweep_defaults.deltas))} (with --quick: "
        f"{','.join(map(str, SweepConfig.quick().deltas))})",
    )
    sw.add_argument(
        "--horizons",
        type=_parse_horizons,
        default=None,
        help=f"default: {','.join(map(str, sweep_defaults.horizons))}",
    )
    sw.add_argument("--predictor", choices=["cv", "lstm", "social_lstm"], default=None)
    sw.add_argument("--test-episodes", type=_positive_int, default=None)
    sw.add_argument("--planner", default=None, help=PLANNER_HELP)
    sw.add_argument("--out", default=None, help="directory (default results/sweeps)")
    sw.add_argument("--cache", default="cache")
    sw.add_argument(
        "--config", default=None, help="a TOML file of a SweepConfig (the config.toml it wrote)"
    )
    sw.add_argument(
        "--no-report", dest="report", action="store_false", help="no report.html at the end"
    )
    _add_executor_args(sw)
    sw.add_argument("--quiet", action="store_true")
    sw.set_defaults(func=_cmd_sweep)


def add_replay_parser(sub: argparse._SubParsersAction) -> None:
    """The ``replay`` command's arguments."""
    rl = sub.add_parser("replay", help="draw or animate one episode of a sweep cell")
    rl.add_argument("results_dir", help="the results folder of cpjax sweep")
    rl.add_argument(
        "--cell", required=True, help="a cell id (or its prefix), or delta=D,H=H[,mode=M]"
    )
    rl.add_argument("--episode", type=_nonneg_int, required=True, help="the episode's index")
    rl.add_argument(
        "--out", default=None, help="the snapshot PNG (default RESULTS/replay_<cell>_e<k>.png)"
    )
    rl.add_argument("--gif", default=None, help="also an animation of the episode")
    rl.add_argument("--cache", default="cache", help="the cache the sweep used")
    rl.add_argument("--quiet", action="store_true")
    rl.set_defaults(func=_cmd_replay)


def add_report_parser(sub: argparse._SubParsersAction) -> None:
    """The ``report`` command's arguments."""
    rp = sub.add_parser(
        "report",
        help="one HTML page of a study's results (no script, no network; it links the "
        "folder's images, --embed puts them inside)",
    )
    rp.add_argument("results_dir", help="a results folder of reproduce, sweep or the shift study")
    rp.add_argument(
        "--out", default=None, help="the page to write (default RESULTS_DIR/report.html)"
    )
    rp.add_argument(
        "--embed",
        action="store_true",
        help="embed every image in the page (one self-contained file to share, several MB) "
        "instead of linking the results folder's files by relative paths",
    )
    rp.add_argument(
        "--screenshot", default=None, help="also a PNG of the page in headless Chromium"
    )
    rp.add_argument("--width", type=_positive_int, default=1280, help="screenshot width (px)")
    rp.add_argument("--height", type=_positive_int, default=1000, help="screenshot height (px)")
    rp.set_defaults(func=_cmd_report)


def add_upgrade_results_parser(sub: argparse._SubParsersAction) -> None:
    """The ``upgrade-results`` command's arguments."""
    up = sub.add_parser(
        "upgrade-results",
        help="rewrite results folders' metrics.json in the current schema (numbers unchanged)",
    )
    up.add_argument("results_dirs", nargs="+", metavar="RESULTS_DIR", help="results folders")
    up.set_defaults(func=_cmd_upgrade_results)


def add_evaluate_parser(sub: argparse._SubParsersAction) -> None:
    """The ``evaluate`` command's arguments."""
    from cpjax.studies.config import EvaluateConfig, Solver

    ev_defaults = EvaluateConfig()
    ev = sub.add_parser("evaluate", help="calibrate, then run MPC episodes on test recordings")
    ev.add_argument("--cal", required=True, help="calibration recordings (.npz)")
    ev.add_argument("--test", required=True, help="test recordings (.npz), one episode each")
    ev.add_argument(
        "--predictor", default=ev_defaults.predictor, help="cv or a checkpoint directory"
    )
    ev.add_argument("--delta", type=float, default=ev_defaults.delta)
    ev.add_argument("--T", type=_positive_int, required=True, help="mission steps")
    ev.add_argument("--H", type=_positive_int, default=None, help="horizon (default T)")
    ev.add_argument(
        "--x0", type=_floats_n(4, "x,y,theta,v"), required=True, help="robot x,y,theta,v"
    )
    ev.add_argument("--goal", type=_floats_n(2, "x,y"), required=True, help="goal x,y")
    ev.add_argument(
        "--eps",
        type=float,
        default=ev_defaults.mpc.eps,
        help="safety distance ε (m) of the planner and the violation metric: the bodies' "
        f"radii, default {ev_defaults.mpc.eps:g} (cpjax.bodies); at 0 violations cannot be "
        "measured",
    )
    ev.add_argument(
        "--no-slack",
        dest="slack",
        action="store_false",
        default=ev_defaults.mpc.slack,
        help="hard region constraints (default: slack on the regions)",
    )
    ev.add_argument(
        "--rho", type=float, default=ev_defaults.mpc.rho, help="slack penalty (default %(default)g)"
    )
    ev.add_argument("--modes", type=lambda s: s.split(","), default=list(ev_defaults.modes))
    ev.add_argument("--solver", choices=list(get_args(Solver)), default=ev_defaults.solver)
    ev.add_argument("--processes", type=_positive_int, default=ev_defaults.processes)
    ev.add_argument("--out", default=None, help="metrics JSON to write")
    ev.add_argument("--quiet", action="store_true")
    ev.set_defaults(func=_cmd_evaluate)


def _default_out(args: argparse.Namespace) -> str:
    """The results folder of ``reproduce`` / ``sweep`` when ``--out`` is not given."""
    if args.command == "sweep":
        return args.out or f"results/sweeps{'_quick' if args.quick else ''}"
    return args.out or f"results/{args.scenario}{'_quick' if args.quick else ''}"


def _outputs(args: argparse.Namespace) -> list[tuple[Path, str, bool]]:
    """What a command will write, as (path, kind, lock beside it): checked and locked
    before any work starts."""
    cmd = args.command
    if cmd in ("reproduce", "sweep"):
        return [(Path(_default_out(args)), "dir", False)]
    if cmd == "upgrade-results":
        from cpjax.results.schema import METRICS_FILE

        for d in args.results_dirs:
            if not Path(d).is_dir():  # before a lock would create it
                raise FileNotFoundError(f"results folder {d} does not exist.")
        return [(Path(d) / METRICS_FILE, "file", True) for d in args.results_dirs]
    if cmd == "train":  # the checkpoint folder is made only when training succeeded
        return [(Path(args.out), "dir", True)]
    if cmd == "report":
        from cpjax.report.html import REPORT_NAME

        if not Path(args.results_dir).is_dir():  # before a lock would create it
            raise FileNotFoundError(f"results folder {args.results_dir} does not exist.")
        page = Path(args.out) if args.out else Path(args.results_dir) / REPORT_NAME
        shot = [(Path(args.screenshot), "file", True)] if args.screenshot else []
        return [(page, "file", True), *shot]
    outs = []
    for attr in ("out", "records", "gif"):
        v = getattr(args, attr, None)
        if v:
            outs.append((Path(v), "file", True))
    if getattr(args, "stats", None):  # cpjax data orca --stats DIR
        outs.append((Path(args.stats), "dir", False))
    return outs


# Exit codes (docs/reliability.md): 0 success; 2 bad input (the command line, a parameter
# value, an input file: change what you pass); 1 the run failed otherwise (output in use,
# an OS error, training diverged, an internal error); 130 interrupted (Ctrl-C).
EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
_BAD_INPUT = (UsageError, ValueError, FileNotFoundError, IsADirectoryError, NotADirectoryError)


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split()) or type(e).__name__
    if isinstance(e, FileNotFoundError) and e.filename and str(e.filename) not in text:
        text += f": {e.filename}"
    return text


def _close_progress_bars() -> None:
    """Close live tqdm bars, so the error line starts on a line of its own."""
    tqdm = sys.modules.get("tqdm")
    for bar in list(getattr(getattr(tqdm, "tqdm", None), "_instances", ()) or ()):
        with contextlib.suppress(Exception):
            bar.close()


def _configure_logging(quiet: bool) -> None:
    """The library logs through ``logging`` (logger "cpjax"); the CLI shows its INFO
    lines on stderr, or only warnings with ``--quiet``."""
    import logging

    logger = logging.getLogger("cpjax")
    if not any(h.get_name() == "cpjax-cli" for h in logger.handlers):
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(message)s"))
        handler.set_name("cpjax-cli")
        logger.addHandler(handler)
    logger.setLevel(logging.WARNING if quiet else logging.INFO)


def redeliver_swallowed_interrupts() -> None:
    """Deliver a Ctrl-C again where a callback swallowed it.

    Python raises KeyboardInterrupt wherever the main thread is when the signal is
    handled. Inside a garbage-collector callback (JAX registers one, ``_xla_gc_callback``)
    the exception is only reported ("Exception ignored in ...") and the run went on to
    its end with exit 0 (measured: one Ctrl-C in seven during an ORCA run). This hook
    turns such a swallowed KeyboardInterrupt into a new interrupt of the main thread,
    50 ms later."""
    import _thread
    import threading

    previous = sys.unraisablehook
    if getattr(previous, "cpjax_redelivers", False):
        return

    def hook(unraisable: Any) -> None:
        if isinstance(unraisable.exc_value, KeyboardInterrupt):
            # from another thread, a little later: an interrupt raised here, or before
            # the callback has returned, would be swallowed the same way
            threading.Timer(0.05, _thread.interrupt_main).start()
            return
        previous(unraisable)

    hook.cpjax_redelivers = True  # type: ignore[attr-defined]  # a marker, set once
    sys.unraisablehook = hook


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``cpjax`` command; returns the exit code (see ``EXIT_*``).

    Expected failures print one ``cpjax: error: ...`` line on stderr; ``--debug``
    (anywhere on the line) re-raises with the traceback instead.
    """
    from cpjax.io import OutputLock, check_dir_target, check_file_target

    process = argv is None  # main() is the process (the console script, python -m)
    if process:
        redeliver_swallowed_interrupts()
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return EXIT_OK
        _configure_logging(quiet=getattr(args, "quiet", False))
        with contextlib.ExitStack() as stack:
            for path, kind, beside in _outputs(args):
                (check_dir_target if kind == "dir" else check_file_target)(path)
                stack.enter_context(OutputLock(path, "file" if beside else "dir"))
            code = int(args.func(args) or 0)
            if code == EXIT_OK and getattr(args, "report", False):
                _report_after_run(args)  # reproduce, sweep: unless --no-report
            return code
    except KeyboardInterrupt:
        if debug:
            raise
        _close_progress_bars()
        executors = sys.modules.get("cpjax.episodes.executors")
        if executors is not None:  # stop the workers now, not after their chunks
            executors.shutdown_local_pools(kill=True)
        print(
            "cpjax: interrupted; files already written are complete (every write is "
            "atomic), the one in progress was discarded.",
            file=sys.stderr,
        )
        if process:
            # a Ctrl-C during an XLA compile leaves its threads running, and the
            # interpreter's teardown then crashed now and then (exit -11 measured, after
            # this message): the outputs are closed and the locks released above, so
            # leave without the teardown
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(EXIT_INTERRUPTED)
        return EXIT_INTERRUPTED
    except Exception as e:
        if debug:
            raise
        _close_progress_bars()
        code = EXIT_BAD_INPUT if isinstance(e, _BAD_INPUT) else EXIT_FAILED
        known = isinstance(e, (*_BAD_INPUT, OSError, RuntimeError, ArithmeticError))
        prefix = "" if known else f"internal error ({type(e).__name__}): "
        suffix = "" if known else " (rerun with --debug for the traceback)"
        print(f"cpjax: error: {prefix}{_one_line(e)}{suffix}", file=sys.stderr)
        return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
