"""The ETH/UCY study (issue #29, was experiments/ethucy_coverage.py) at a tiny size on a
synthetic ETH/UCY folder: its outputs in the schema, its numbers against the conformal
quantile and the constant-velocity errors computed by hand, its LSTM read back from the
study cache on a rerun, its bad configs refused by name and the command line's
options."""

from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np
import pytest

from cpjax import configfile
from cpjax.cli import build_parser, main
from cpjax.io import read_json
from cpjax.results.schema import read_file
from cpjax.studies import EthucyConfig, EthucyStudy

OBS, PRED = 3, 4


def _scene(path, seed: int, frames: int = 24, peds: int = 3) -> None:
    """``peds`` pedestrians walking with random-walk velocities through ``frames``
    samples (frame ids 10 apart), written as ``frame ped x y`` lines."""
    rng = np.random.default_rng(seed)
    lines = []
    for j in range(peds):
        p, v = rng.normal(0, 3, 2), rng.normal(0, 0.5, 2)
        for f in range(frames):
            lines.append(f"{10 * f} {j + 1} {p[0]:.4f} {p[1]:.4f}")
            v = v + rng.normal(0, 0.1, 2)
            p = p + 0.4 * v
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("ethucy")
    for i, name in enumerate(("a", "b", "v", "t")):
        _scene(d / f"{name}.txt", seed=i)
    spec = {"zara1": {"train": ["a.txt", "b.txt"], "val": ["v.txt"], "test": ["t.txt"]}}
    (d / "splits.json").write_text(json.dumps({"benchmarks": spec}))
    return d


def tiny(folder) -> EthucyConfig:
    return EthucyConfig(
        data=str(folder),
        benchmarks=("zara1",),
        predictors=("cv", "lstm"),
        obs=OBS,
        pred=PRED,
        max_train=80,
        max_val=20,
        epochs=1,
        reps=3,
        delta=0.4,
    )


@pytest.fixture(scope="module")
def ethucy(folder, tmp_path_factory):
    root = tmp_path_factory.mktemp("run")
    out, cache = root / "out", root / "cache"
    doc = EthucyStudy(tiny(folder)).run(out, cache, progress=False)
    return doc, out, cache


def test_ethucy_study_writes_its_outputs_in_the_schema(ethucy, folder):
    doc, out, cache = ethucy
    for f in ("coverage.json", "table.md", "metrics.json", "config.toml", "radius_vs_horizon.png"):
        assert (out / f).stat().st_size > 0, f
    d = read_file(out / "metrics.json")
    assert d.study == "ethucy" and d.cells == () and len(d.regions) == 1 and d.summary
    assert len(d.regions[0]["C"]) == 4  # two predictors, exchangeable and shifted
    assert configfile.load(EthucyConfig, out / "config.toml") == tiny(folder)
    legacy = read_json(out / "coverage.json")
    assert legacy["experiment"] == "ethucy_coverage" and legacy["pred"] == PRED
    assert legacy["results"] == doc["results"]
    r = doc["results"]["zara1"]
    assert list(r["models"]) == ["constant_velocity", "lstm"]
    assert list(r["training"]) == ["lstm"] and r["training"]["lstm"]["train_log"]
    # the LSTM's checkpoint is in the study cache, keyed by its train and val windows
    from cpjax.data.ethucy import load_benchmark
    from cpjax.studies import StudyCache

    cfg = tiny(folder)
    kw = {"obs": OBS, "pred": PRED, "num_agents": cfg.agents, "stride": cfg.train_stride}
    from cpjax.studies.ethucy import subsample

    tr, va = (load_benchmark(folder, "zara1", s, **kw) for s in ("train", "val"))
    assert len(tr) <= cfg.max_train  # all the train windows: no subset
    va = subsample(va, cfg.max_val, cfg.seed)  # a seeded subset of the val windows
    assert r["windows"] == {"train": len(tr), "val": cfg.max_val, "test": r["windows"]["test"]}
    spec = EthucyStudy(cfg).predictor_spec("zara1", "lstm")
    ckpt = StudyCache(cache).checkpoint_dir(spec, tr, va)
    assert ckpt.name.startswith("ethucy_zara1_lstm_")
    assert [p.name for p in (cache / "models").iterdir()] == [ckpt.name]
    assert "| zara1 | constant_velocity |" in (out / "table.md").read_text()


def test_ethucy_numbers_are_the_quantile_and_errors_by_hand(ethucy, folder):
    """Constant velocity's ADE/FDE, its shifted C_{τ|0} and coverage, and the first
    exchangeable half, recomputed from the windows with numpy alone."""
    from cpjax.data import split_indices
    from cpjax.data.ethucy import load_benchmark

    doc, _, _ = ethucy
    cfg = tiny(folder)
    kw = {"obs": OBS, "pred": PRED, "num_agents": cfg.agents}
    tr = load_benchmark(folder, "zara1", "train", stride=cfg.train_stride, **kw)
    te = load_benchmark(folder, "zara1", "test", stride=cfg.test_stride, **kw)
    assert len(tr) <= cfg.max_train  # no subset drawn: these are the study's windows

    def scores(traj):  # R[k, τ] = max_j ‖Y − Ŷ‖ of constant velocity from t0 = OBS − 1
        p = traj.pos.astype(np.float64)
        v = p[:, OBS - 1] - p[:, OBS - 2]
        tau = np.arange(1, PRED + 1)[None, :, None, None]
        pred = p[:, OBS - 1][:, None] + tau * v[:, None]
        return np.linalg.norm(p[:, OBS:] - pred, axis=-1)  # [K, PRED, N]

    e = scores(te)[:, :, 0]
    m = doc["results"]["zara1"]["models"]["constant_velocity"]
    assert m["ade_m"] == pytest.approx(e.mean(), rel=1e-5)
    assert m["fde_m"] == pytest.approx(e[:, -1].mean(), rel=1e-5)

    def quantile(R):  # Theorem 1's per-τ 1 − δ/T quantile of f64[K, PRED]
        p = math.ceil((len(R) + 1) * (1 - cfg.delta / PRED))
        return np.sort(R, 0)[p - 1] if p <= len(R) else np.full(PRED, np.inf)

    R_tr, R_te = scores(tr).max(-1), scores(te).max(-1)
    C = quantile(R_tr)
    np.testing.assert_allclose(m["C_t0_shifted"], C, rtol=1e-5)
    sh = m["shifted"]
    assert (sh["covered"], sh["total"]) == (int((R_te <= C).all(1).sum()), len(te))
    assert sh["K_cal"] == len(tr)
    i_cal, i_te = split_indices(len(te), [0.5, 0.5], seed=cfg.seed)
    C0 = quantile(R_te[i_cal])
    first = m["exchangeable"]["first_split"]
    assert first["covered"] == int((R_te[i_te] <= C0).all(1).sum())
    assert m["exchangeable"]["K_cal"] == len(te) // 2


def test_a_rerun_reads_the_checkpoint_back_with_the_same_numbers(ethucy, folder, tmp_path):
    doc, _, cache = ethucy
    again = EthucyStudy(tiny(folder)).run(tmp_path / "out", cache, progress=False)
    assert again["predictor"]["zara1"]["lstm"]["cached_checkpoint"] is True
    assert doc["predictor"]["zara1"]["lstm"]["cached_checkpoint"] is False
    assert again["results"] == doc["results"]


def test_the_report_reads_the_ethucy_folder(ethucy):
    from cpjax.report.html import render
    from cpjax.report.study import load

    _, out, _ = ethucy
    page = render(load(out))
    assert "No episode cells" in page and "Verdict per cell" not in page
    assert "ETH/UCY study" in page  # the figure's caption names this study
    figs = re.findall(r'<img src="([^"]*\.png)"', page)  # linked from out/report.html
    assert len(figs) >= 1 and all((out / f).is_file() for f in figs)
    assert page.count("<svg") >= 1 and '<img src="data:' not in page
    assert render(load(out), embed=True).count('<img src="data:image/png') == len(figs)


def test_ethucy_config_refuses_bad_values_by_name():
    with pytest.raises(ValueError, match=r"EthucyConfig.benchmarks\[...\].*got 'zara3'"):
        EthucyConfig(benchmarks=("eth", "zara3"))
    with pytest.raises(ValueError, match=r"EthucyConfig.benchmarks names one twice"):
        EthucyConfig(benchmarks=("eth", "eth"))
    with pytest.raises(ValueError, match=r"EthucyConfig.predictors\[...\].*got 'gru'"):
        EthucyConfig(predictors=("cv", "gru"))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"EthucyConfig.reps.*got 1"):
        EthucyConfig(reps=1)
    with pytest.raises(ValueError, match=r"EthucyConfig.delta.*got 1.5"):
        EthucyConfig(delta=1.5)
    with pytest.raises(ValueError, match=r"EthucyConfig.obs.*got 1"):
        EthucyConfig(obs=1)


def test_the_study_refuses_a_folder_without_splits(tmp_path):
    cfg = dataclasses.replace(EthucyConfig.quick(), data=str(tmp_path))
    with pytest.raises(FileNotFoundError, match=r"EthucyConfig.data = .* has no splits.json"):
        EthucyStudy(cfg).run(tmp_path / "out", tmp_path / "cache", progress=False)


def test_the_command_line_runs_the_ethucy_study_and_refuses_other_options(tmp_path, capsys):
    args = build_parser().parse_args(["reproduce", "ethucy", "--quick", "--data", "ETH"])
    assert (args.scenario, args.quick, args.data) == ("ethucy", True, "ETH")
    out = ["--out", str(tmp_path / "o")]
    assert main(["reproduce", "ethucy", *out]) == 2
    assert "the ethucy study reads the ETH/UCY folder: pass --data" in capsys.readouterr().err
    for argv, flag in (
        (["reproduce", "ethucy", "--data", "x", "--predictor", "lstm"], "--predictor"),
        (["reproduce", "ethucy", "--data", "x", "--planner", "cbf"], "--planner"),
        (["reproduce", "ethucy", "--data", "x", "--test-episodes", "3"], "--test-episodes"),
    ):
        assert main([*argv, *out]) == 2, argv
        assert f"{flag} is not an option of the ethucy study" in capsys.readouterr().err


def test_the_command_line_passes_data_to_the_config(folder, tmp_path):
    cfg = dataclasses.replace(tiny(folder), data="", predictors=("cv",))
    path = tmp_path / "c.toml"
    path.write_text(configfile.dumps(cfg))
    out = tmp_path / "o"
    argv = ["reproduce", "ethucy", "--config", str(path), "--data", str(folder)]
    assert main([*argv, "--out", str(out), "--quiet", "--no-report"]) == 0
    assert configfile.load(EthucyConfig, out / "config.toml").data == str(folder)
    assert list(read_json(out / "coverage.json")["results"]["zara1"]["models"]) == [
        "constant_velocity"
    ]
