import json
import subprocess
import sys

import pytest

from cpjax import __version__
from cpjax.cli import main
from cpjax.results.schema import read_file


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert __version__ in capsys.readouterr().out


def test_help_lists_commands():
    out = subprocess.run(
        [sys.executable, "-m", "cpjax.cli", "--help"], capture_output=True, text=True, check=True
    ).stdout
    assert "calibrate" in out and "data" in out


def test_data_then_calibrate(tmp_path, capsys):
    cal, test, out = tmp_path / "c.npz", tmp_path / "t.npz", tmp_path / "tab.json"
    assert main(["data", "synthetic", "--num", "300", "--seed", "1", "--out", str(cal)]) == 0
    assert main(["data", "synthetic", "--num", "100", "--seed", "2", "--out", str(test)]) == 0
    rc = main(
        [
            "calibrate",
            "--data",
            str(cal),
            "--test",
            str(test),
            "--delta",
            "0.2",
            "--T",
            "10",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["table"]["K"] == 300 and len(res["table"]["C"]) == 10
    assert res["coverage"]["joint_t0"]["total"] == 100
    assert "versions" in res["provenance"]


def test_bad_delta_is_a_clear_error(tmp_path, capsys):
    cal = tmp_path / "c.npz"
    main(["data", "synthetic", "--num", "50", "--out", str(cal)])
    assert main(["calibrate", "--data", str(cal), "--delta", "1.5"]) == 2
    assert "delta must lie strictly between 0 and 1" in capsys.readouterr().err


def test_data_orca(tmp_path, capsys):
    out = tmp_path / "o.npz"
    rc = main(
        [
            "data",
            "orca",
            "--num",
            "12",
            "--seed",
            "0",
            "--batch-size",
            "8",
            "--quiet",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    from cpjax.data import Trajectories

    tr = Trajectories.load(out)
    assert tr.pos.shape == (12, 41, 3, 2) and tr.dt == 0.125 and tr.t0 == 20
    assert tr.meta["config"]["num_agents"] == 3 and tr.meta["seed"] == 0
    assert "kept of" in capsys.readouterr().out


def test_evaluate_runs_episodes_and_writes_metrics(tmp_path, capsys):
    cal, test, out = tmp_path / "c.npz", tmp_path / "t.npz", tmp_path / "m.json"
    common = ["--agents", "2", "--steps", "12", "--t0", "3", "--dt", "0.25"]
    for num, seed, path in ((60, 1, cal), (3, 2, test)):
        argv = ["data", "synthetic", "--num", str(num), "--seed", str(seed), "--out", str(path)]
        assert main([*argv, *common]) == 0
    argv = ["evaluate", "--cal", str(cal), "--test", str(test), "--delta", "0.9", "--T", "6"]
    argv += ["--x0=-3,0,0,0", "--goal", "3,0", "--out", str(out), "--quiet", "--solver", "osqp"]
    assert main(argv) == 0
    doc = read_file(out)
    assert doc.study == "evaluate" and {c.keys["mode"] for c in doc.cells} == {"open", "closed"}
    assert doc.cell(mode="closed").metrics.episodes == 3
    printed = capsys.readouterr().out
    assert "guarantee" in printed
    for mode in ("open", "closed"):  # one line per controller, led by its verdict
        v = doc.cell(mode=mode).metrics.verdict.text
        assert f"{mode} loop: {v} at δ=0.9" in printed
    assert "verdicts: HELD: " in printed and "CERTIFIED: " in printed


def test_evaluate_writes_its_one_file_and_nothing_else(tmp_path, monkeypatch, capsys):
    """The evaluate study writes the --out file only (no config.toml, no cache folder,
    no records), the schema's document with the skeleton's timings and provenance; and
    the library's EvaluateStudy gives the document the command line wrote."""
    from cpjax.studies.config import EvaluateConfig
    from cpjax.studies.evaluate import EvaluateStudy

    monkeypatch.chdir(tmp_path)
    common = ["--agents", "2", "--steps", "12", "--t0", "3", "--dt", "0.25"]
    for num, seed, path in ((60, 1, "c.npz"), (2, 2, "t.npz")):
        argv = ["data", "synthetic", "--num", str(num), "--seed", str(seed), "--out", path]
        assert main([*argv, *common]) == 0
    (tmp_path / "out").mkdir()
    argv = ["evaluate", "--cal", "c.npz", "--test", "t.npz", "--delta", "0.9", "--T", "6"]
    argv += ["--x0=-3,0,0,0", "--goal", "3,0", "--out", "out/m.json", "--quiet"]
    assert main([*argv, "--solver", "osqp", "--modes", "closed"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.npz", "out", "t.npz"]
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["m.json"]
    doc = json.loads((tmp_path / "out" / "m.json").read_text())
    assert set(doc["timings_s"]) >= {"data", "calibration", "closed_loop"}
    assert doc["provenance"]["config"]["cal"] == "c.npz" and "records" not in doc
    cfg = EvaluateConfig(
        cal="c.npz", test="t.npz", delta=0.9, T=6, x0=(-3, 0, 0, 0), goal=(3, 0),
        modes=("closed",), solver="osqp",
    )  # fmt: skip
    again = EvaluateStudy(cfg).run(None, progress=False)  # None: nothing written
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.npz", "out", "t.npz"]
    mine, theirs = again["cells"][0]["metrics"], doc["cells"][0]["metrics"]
    for m in (mine, theirs):
        m.pop("solve_time_s"), m.pop("wall_s", None)
    assert again["table"] == doc["table"] and mine == theirs


def test_data_intersection_and_import(tmp_path, capsys):
    out, rec, back = tmp_path / "i.npz", tmp_path / "rec.csv", tmp_path / "b.npz"
    argv = ["data", "intersection", "--num", "3", "--duration", "6", "--history", "2"]
    assert main([*argv, "--out", str(out), "--records", str(rec)]) == 0
    from cpjax.data import Trajectories

    a = Trajectories.load(out)
    assert a.pos.shape == (3, 13, 4, 2) and a.t0 == 4  # 6 s at 2 Hz, 2 s of history
    assert main(["data", "import", str(rec), "--dt", "0.5", "--t0", "4", "--out", str(back)]) == 0
    b = Trajectories.load(back)
    assert b.pos.shape == a.pos.shape
    import numpy as np

    np.testing.assert_allclose(b.pos, a.pos, atol=1e-6)
    bad = tmp_path / "bad.csv"
    bad.write_text("agent_id,time,x\n1,0,0\n")
    assert main(["data", "import", str(bad), "--dt", "0.5", "--out", str(back)]) == 2
    assert "lacks" in capsys.readouterr().err


def test_data_orca_same_seed_same_bytes_any_batch_size(tmp_path, capsys):
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    common = ["data", "orca", "--num", "12", "--seed", "5", "--quiet"]
    assert main([*common, "--batch-size", "8", "--out", str(a)]) == 0
    assert main([*common, "--batch-size", "70", "--out", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes()
    side = json.loads((tmp_path / "a.run.json").read_text())
    assert side["report"]["wall_time_s"] > 0 and side["provenance"]["seed"] == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "a.npz",
        "a.run.json",
        "b.npz",
        "b.run.json",
    ]


def test_the_defaults_are_read_from_the_config_dataclasses():
    """cpjax train / evaluate / sweep copy no default: they read TrainConfig,
    EvaluateConfig and SweepConfig."""
    from cpjax.cli import build_parser
    from cpjax.predictors import TrainConfig
    from cpjax.studies import EvaluateConfig, SweepConfig

    p = build_parser()
    tr = p.parse_args(["train", "--data", "d.npz", "--out", "o"])
    t = TrainConfig()
    assert (tr.lr, tr.epochs, tr.batch_size, tr.seed) == (t.lr, t.epochs, t.batch_size, t.seed)
    ev = p.parse_args(
        ["evaluate", "--cal", "c", "--test", "t", "--T", "5", "--x0=0,0,0,0", "--goal", "1,0"]
    )
    e = EvaluateConfig()
    assert (ev.rho, ev.slack, ev.eps, ev.delta) == (e.mpc.rho, e.mpc.slack, e.mpc.eps, e.delta)
    assert (ev.modes, ev.solver, ev.processes) == (list(e.modes), e.solver, e.processes)
    assert ev.predictor == e.predictor
    assert (
        p.parse_args(
            [
                "evaluate",
                "--cal",
                "c",
                "--test",
                "t",
                "--T",
                "5",
                "--x0=0,0,0,0",
                "--goal",
                "1,0",
                "--no-slack",
            ]
        ).slack
        is False
    )
    help_text = p._subparsers._group_actions[0].choices["sweep"].format_help()
    assert ",".join(map(str, SweepConfig().deltas)) in help_text


def test_workers_and_scheduler_are_one_choice(tmp_path, capsys):
    from cpjax.cli import main

    code = main(["sweep", "--workers", "2", "--scheduler", "tcp://h:8786", "--out", str(tmp_path)])
    assert code == 2
    assert "give one" in capsys.readouterr().err
    code = main(["replay", str(tmp_path / "none"), "--cell", "x", "--episode", "0"])
    assert code == 2
    assert "not a results folder" in capsys.readouterr().err


def test_reproduce_runs_the_studies_on_scenario_1_and_refuses_their_wrong_options(tmp_path, capsys):
    from cpjax.cli import BASED_STUDIES, main

    assert set(BASED_STUDIES) == {"shift", "adaptive", "planners"}
    for name in BASED_STUDIES:
        out = str(tmp_path / name)
        assert main(["reproduce", name, "--data", "x", "--out", out]) == 2
        assert f"not an option of the {name} study" in capsys.readouterr().err
        assert main(["reproduce", name, "--episodes", "3", "--out", out]) == 2
        assert "--test-episodes" in capsys.readouterr().err


def test_reproduce_refuses_the_crowds_options_for_another_study(tmp_path, capsys):
    out = str(tmp_path / "out")
    assert main(["reproduce", "scenario1", "--data", "x", "--out", out]) == 2
    err = capsys.readouterr().err
    assert "not options of scenario1" in err and "crowds, regions and ethucy" in err
    assert not (tmp_path / "out").exists()
