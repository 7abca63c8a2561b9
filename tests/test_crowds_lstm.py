"""cpjax's LSTMs in the crowds study (issue #28): trained only on ETH/UCY scenes that
are none of the study's scenes or calibration scenes; their forecasts of a run are the
LSTM's own prediction from the run's 8-step window; padded agents change nothing; a
missing ETH/UCY folder is refused naming the fix; a tiny study writes cells keyed by the
model's checkpoint."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import jax
import numpy as np
import pytest

from cpjax.data.crowds import HISTORY, CrowdProtocol
from cpjax.studies.config import CrowdLSTMConfig, CrowdsConfig
from cpjax.studies.crowds import CrowdsStudy, cell_fields

SHARED = Path(__file__).resolve().parents[2] / "shared/data"
FORECASTS = Path(os.environ.get("CPJAX_FORECASTS", SHARED / "trajectronpp_forecasts"))
ETHUCY = Path(os.environ.get("CPJAX_ETHUCY", SHARED / "ethucy"))
needs_data = pytest.mark.skipif(
    not (FORECASTS.exists() and ETHUCY.exists()),
    reason=f"forecasts or ETH/UCY scenes not found at {FORECASTS}, {ETHUCY}",
)
P = CrowdProtocol()
#: the ETH/UCY scene files of the crowd scenes (splits.json's test splits)
FILES = {"eth": "biwi_eth", "hotel": "biwi_hotel", "zara1": "crowds_zara01"}


def _lstm(model: str, seed: int = 1):
    """A small LSTM with random weights (its output layer too, so it is not constant
    velocity): the forecasts' plumbing does not need a trained one."""
    from cpjax.predictors.lstm import LSTMConfig, LSTMPredictor

    cfg = LSTMConfig(model=model, hidden=8, embed=8, pool_dim=4, scale=0.4)
    params = LSTMPredictor.init_params(cfg, jax.random.key(seed))
    leaves, tree = jax.tree.flatten(params)
    keys = jax.random.split(jax.random.key(seed + 1), len(leaves))
    leaves = [x + 0.3 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys, strict=True)]
    return LSTMPredictor(cfg, jax.tree.unflatten(tree, leaves))


@pytest.fixture(scope="module")
def zara1():
    from cpjax.data.crowds import load_forecasts, scene_tracks

    fc = load_forecasts(FORECASTS, "zara1")
    return fc, scene_tracks(fc)


# --- the training scenes ----------------------------------------------------------------


@needs_data
@pytest.mark.parametrize(
    "scenes, calibration",
    [(("eth", "hotel", "zara1"), ("eth", "hotel", "zara1")), (("zara1",), ("hotel", "zara1"))],
)
def test_the_training_scenes_are_none_of_the_scenes_or_calibration_scenes(scenes, calibration):
    from cpjax.data.ethucy import scene_split

    split = scene_split(ETHUCY, scenes + calibration)
    never = {FILES[s] for s in scenes + calibration}
    assert split.scenes and not never & set(split.scenes)
    for path in split.train + split.val:
        assert not any(path.name.startswith(f) for f in never), path
    assert {"crowds_zara02", "crowds_zara03", "students001", "students003", "uni_examples"} <= set(
        split.scenes
    )
    if "eth" not in scenes + calibration:
        assert "biwi_eth" in split.scenes  # what is no crowd scene here is a training scene


@needs_data
def test_a_calibration_scene_put_in_the_training_scenes_is_refused(tmp_path):
    from cpjax.data.ethucy import scene_split

    with pytest.raises(ValueError, match="'hotel'.*calibration and test scenes are never"):
        scene_split(ETHUCY, ("zara1", "hotel"), ("uni_examples", "biwi_hotel"))
    # through the study: hotel is only a calibration scene of the zara1 runs
    cfg = CrowdsConfig(
        forecasts=str(FORECASTS),
        ethucy=str(ETHUCY),
        predictor="lstm",
        scenes=("zara1",),
        calibration_scenes=("hotel", "zara1"),
        lstm=CrowdLSTMConfig(scenes=("biwi_hotel",)),
    )
    with pytest.raises(ValueError, match="never training scenes"):
        CrowdsStudy(cfg).training_windows(P.dt)
    ok = dataclasses.replace(cfg, lstm=CrowdLSTMConfig(scenes=("uni_examples",), agents=2))
    split, train, val = CrowdsStudy(ok).training_windows(P.dt)
    assert split.scenes == ("uni_examples",)
    assert [f["file"] for f in train.meta["files"]] == [
        str(ETHUCY / "train/uni_examples_train.txt")
    ]
    assert [f["file"] for f in val.meta["files"]] == [str(ETHUCY / "val/uni_examples_val.txt")]
    # the crowd runs' history and horizon, at the protocol's step
    assert train.t0 == HISTORY - 1 and train.num_steps == HISTORY + P.horizon
    assert train.dt == P.dt == val.dt


# --- the forecasts ----------------------------------------------------------------------


@needs_data
@pytest.mark.parametrize("model", ["lstm", "social_lstm"])
def test_the_forecasts_of_a_run_are_the_lstms_own_prediction_on_its_window(zara1, model):
    """Every present agent of three runs at every mission step: the predictor's forecast
    equals ``LSTMPredictor.predict`` on the run's own 8 steps with every observation
    (a pedestrian's first one too, which the run hides: the same runs with
    ``first_step="shown"``), computed here one agent at a time (the LSTM) or one step
    at a time with the run's agents (the social LSTM, whose forecast depends on its
    neighbours); and with ``history="shown"`` on what the run shows."""
    from cpjax.data.crowds import calibration_tasks, crowd_episodes
    from cpjax.episodes.crowd_runs import crowd_predictor, pad_agents, width
    from cpjax.predictors import prediction_sweep
    from cpjax.predictors.windowed import window_forecasts

    fc, tracks = zara1
    lstm = _lstm(model)
    Tm, Hm = 12, 6
    tasks = calibration_tasks(tracks, 600, Tm, Hm, stride=97)[:3]
    ep = crowd_episodes(tracks, tasks, Tm, Hm)
    ep = pad_agents(ep, width(ep.agents.num_agents))
    one = jax.jit(lambda p, v: lstm.predict(lstm.params, p, v, HISTORY - 1, Hm))
    newcomers = 0
    for history, first_step in (("observed", "shown"), ("shown", "hidden")):
        sf = window_forecasts(lstm, tracks, HISTORY, P.horizon, history=history)
        pred, _, _ = prediction_sweep(
            crowd_predictor(model, None, ep, tracks, sf), ep.agents, Tm, Hm
        )
        pred = np.asarray(pred)
        ref = crowd_episodes(tracks, tasks, Tm, Hm, first_step=first_step)  # the inputs
        pos, valid, t0 = ref.agents.pos, ref.agents.valid, ref.agents.t0
        checked = 0
        for k in range(len(tasks)):
            for t in range(Tm):
                s = t0 + t
                win = slice(s - HISTORY + 1, s + 1)
                if model == "social_lstm":
                    mine = np.asarray(one(pos[k, win], valid[k, win]))
                for j in np.flatnonzero(ep.agents.valid[k, s]):
                    i = int(np.flatnonzero(ref.ped_ids[k] == ep.ped_ids[k, j])[0])
                    if model == "lstm":  # alone: the LSTM sees no other agent
                        got = np.asarray(one(pos[k, win][:, [i]], valid[k, win][:, [i]]))[:, 0]
                    else:
                        got = mine[:, i]
                    np.testing.assert_allclose(pred[t, :, j, :, k], got, atol=1e-4, rtol=0)
                    checked += 1
                    # a pedestrian the run shows for the first time, observed before
                    newcomers += bool(
                        history == "observed"
                        and valid[k, s - 1, i]
                        and not ep.agents.valid[k, s - 1, j]
                    )
        assert checked > 50
    assert newcomers > 0  # the case the observed window changes is among those checked
    # and it is a prediction, not the truth nor constant velocity
    truth = ep.agents.pos[0, None, None, t0 + 1 : t0 + 1 + Hm][:1]
    assert np.abs(pred[:, :, :, :, 0] - truth).max() > 0.1


@needs_data
def test_padded_agents_do_not_change_the_social_lstms_forecasts(zara1):
    from cpjax.data.crowds import calibration_tasks, crowd_episodes
    from cpjax.episodes.crowd_runs import crowd_predictor, pad_agents
    from cpjax.predictors import prediction_sweep
    from cpjax.predictors.windowed import window_forecasts

    lstm = _lstm("social_lstm")
    # the model itself: absent columns anywhere (some inside the pooling grid of the
    # present agents, some far, some NaN) leave the present agents' forecast as it is
    rng = np.random.default_rng(0)
    pos = rng.normal(0, 2, (HISTORY, 4, 2)).astype(np.float32)
    valid = np.ones((HISTORY, 4), bool)
    valid[:3, 3] = False  # an agent entering
    extra = np.concatenate(
        [rng.normal(0, 1.5, (HISTORY, 5, 2)), np.full((HISTORY, 1, 2), np.nan)], 1
    )
    ppos = np.concatenate([pos, extra.astype(np.float32)], 1)
    pvalid = np.concatenate([valid, np.zeros((HISTORY, 6), bool)], 1)
    base = np.asarray(lstm.predict(lstm.params, pos, valid, HISTORY - 1, 5))
    padded = np.asarray(lstm.predict(lstm.params, ppos, pvalid, HISTORY - 1, 5))
    np.testing.assert_allclose(padded[:, :4], base, atol=1e-5, rtol=0)
    assert np.isfinite(padded[:, :4]).all()
    # a neighbour that is present does change them (the check above can fail)
    pvalid[:, 4] = True
    moved = np.asarray(lstm.predict(lstm.params, np.nan_to_num(ppos), pvalid, HISTORY - 1, 5))
    assert np.abs(moved[:, :4] - base).max() > 1e-4
    # the crowd runs: the same runs padded to 16 or 64 agent columns
    fc, tracks = zara1
    sf = window_forecasts(lstm, tracks, HISTORY, P.horizon)
    ep = crowd_episodes(tracks, calibration_tasks(tracks, 500, 10, 4, stride=131)[:3], 10, 4)
    out = []
    for n in (16, 64):
        e = pad_agents(ep, n)
        out.append(
            np.asarray(
                prediction_sweep(
                    crowd_predictor("social_lstm", None, e, tracks, sf), e.agents, 10, 4
                )[0]
            )
        )
    np.testing.assert_array_equal(out[1][:, :, :16], out[0])


# --- the configuration and the command line ---------------------------------------------


def test_a_missing_ethucy_folder_is_refused_naming_the_fix(tmp_path, capsys):
    from cpjax.cli import main

    for model in ("lstm", "social_lstm"):
        out = tmp_path / model
        assert (
            main(["reproduce", "crowds", "--data", "f", "--predictor", model, "--out", str(out)])
            == 2
        )
        err = capsys.readouterr().err
        assert "--ethucy PATH" in err and "cpjax: error:" in err
    cfg = CrowdsConfig(forecasts=str(tmp_path), predictor="social_lstm")  # a config file's
    with pytest.raises(ValueError, match=r"pass --ethucy PATH .*or set ethucy in the config"):
        CrowdsStudy(cfg).run(tmp_path / "o", tmp_path / "cache", progress=False)
    assert main(["reproduce", "ethucy", "--ethucy", "x", "--out", str(tmp_path / "e")]) == 2
    assert "--ethucy is an option of the crowds study" in capsys.readouterr().err


def test_the_default_cells_keep_their_ids_and_a_models_cells_are_keyed_by_it():
    d = cell_fields(CrowdsConfig(), "protocol")
    assert not {"ethucy", "lstm", "model"} & d.keys()  # the ids from before the option
    cfg = CrowdsConfig(predictor="lstm", ethucy="somewhere")
    with pytest.raises(ValueError, match="keyed by its checkpoint"):
        cell_fields(cfg, "protocol")
    a = cell_fields(cfg, "protocol", {"checkpoint": "crowds_lstm_1", "params_sha256": "x"})
    b = cell_fields(cfg, "protocol", {"checkpoint": "crowds_lstm_2", "params_sha256": "y"})
    assert a != b and a["predictor"] == "lstm"
    other = dataclasses.replace(cfg, ethucy="elsewhere")  # the folder's name: not its content
    assert cell_fields(other, "protocol", a["model"]) == a


# --- the study ----------------------------------------------------------------------------


@needs_data
def test_a_tiny_crowds_study_with_an_lstm_writes_cells_keyed_by_its_checkpoint(tmp_path):
    from cpjax.io import read_jsonl
    from cpjax.studies.cache import cache_key

    short = dataclasses.replace(P, steps=P.warmup + 4, horizon=3, start_frames=(100,))
    cfg = CrowdsConfig(
        forecasts=str(FORECASTS),
        ethucy=str(ETHUCY),
        predictor="lstm",
        lstm=CrowdLSTMConfig(
            scenes=("uni_examples",), agents=2, max_train=48, max_val=16, epochs=1, hidden=8
        ),
        scenes=("zara1",),
        calibration_scenes=("hotel", "zara1"),
        protocol=short,
        policies=("bonferroni",),
        episodes=0,
        delta=0.5,
        cal_stride=40,
        processes=1,
    )
    out, cache = tmp_path / "crowds", tmp_path / "cache"
    doc = CrowdsStudy(cfg).run(out, cache, progress=False)
    rows = read_jsonl(out / "cells.jsonl")
    assert [(r["part"], r["scene"], r["policy"], r["runs"]) for r in rows] == [
        ("protocol", "zara1", "bonferroni", 1)
    ]
    info = doc["predictor"]
    assert info["training_scenes"] == ["uni_examples"] and info["cached_checkpoint"] is False
    assert info["windows"]["obs"] == HISTORY and info["dt"] == P.dt
    acc = info["val_accuracy"]
    assert acc["model"]["ade_m"] > 0 and acc["constant_velocity"]["ade_m"] > 0
    (ckpt,) = (cache / "models").iterdir()
    assert info["identity"]["checkpoint"] == ckpt.name and ckpt.name.startswith("crowds_lstm_")
    want = cache_key(
        [cell_fields(cfg, "protocol", info["identity"]), "protocol", "zara1", "bonferroni"]
    )
    assert rows[0]["id"] == want
    assert doc["calibration"]["zara1"].keys() == {"hotel"}
    assert "cpjax's LSTM" in (out / "table.md").read_text()
    again = CrowdsStudy(cfg).run(out, cache, progress=False)  # the checkpoint read back
    assert again["cells_computed_this_run"] == 0 and again["predictor"]["cached_checkpoint"]
    assert again["predictor"]["identity"] == info["identity"]
