"""Study configs as TOML: a round trip gives the same dataclass, unknown keys and bad
values are refused by name, and the CLI takes --config."""

import dataclasses

import pytest

from cpjax import configfile
from cpjax.cli import main
from cpjax.planning import MPCConfig
from cpjax.studies import Scenario1Config, Scenario2Config, ShiftConfig, ShiftLevel, SweepConfig

CONFIGS = [
    Scenario1Config(),
    Scenario1Config.quick(),
    dataclasses.replace(Scenario1Config(), mpc=MPCConfig(max_iter_warm=None, eps=0.0)),
    Scenario2Config(),
    dataclasses.replace(Scenario2Config(), recordings_path="/data/rec ×.csv"),
    ShiftConfig(),
    ShiftConfig(levels=(ShiftLevel("a", 1.1), ShiftLevel("b", 1.0, 5))),
    SweepConfig(deltas=(0.1,), horizons=(4, 8)),
]


@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda c: type(c).__name__)
def test_round_trip_gives_the_same_config(cfg, tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(configfile.dumps(cfg))
    assert configfile.load(type(cfg), path) == cfg


def test_a_partial_file_keeps_the_defaults(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("delta = 0.1\n[mpc]\nrho = 50.0\n")
    cfg = configfile.load(Scenario1Config, path)
    assert cfg.delta == 0.1 and cfg.mpc.rho == 50.0
    assert cfg.mpc.eps == Scenario1Config().mpc.eps and cfg.T == Scenario1Config().T


@pytest.mark.parametrize(
    "text, match",
    [
        ("deltaa = 0.1\n", "deltaa"),
        ("[mpc]\nrhoo = 1.0\n", "rhoo"),
        ("[mpc]\neps = -1.0\n", "eps"),
        ("split = [1, 2]\n", "split"),
        ("delta = \n", "TOML"),
    ],
)
def test_bad_files_are_refused_by_name(text, match, tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        configfile.load(Scenario1Config, path)


def test_cli_refuses_a_bad_config_before_any_work(tmp_path, capsys):
    path = tmp_path / "c.toml"
    path.write_text("[mpc]\nbogus = 1\n")
    code = main(["reproduce", "scenario1", "--config", str(path), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "bogus" in err
    code = main(["sweep", "--config", str(path), "--quick", "--out", str(tmp_path / "o")])
    assert code == 2 and "--quick" in capsys.readouterr().err
