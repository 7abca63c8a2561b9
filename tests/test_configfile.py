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


@pytest.mark.parametrize(
    "text, match",
    [
        # issue #30: a quoted boolean used to run with slack on and exit 0
        (
            '[mpc]\nslack = "false"\n',
            r'mpc\.slack = "false" is a string; MPCConfig\.slack must '
            r"be true or false .* Write false, without quotes",
        ),
        ('[mpc]\nslack = "yes"\n', r'mpc\.slack = "yes" is a string'),
        ("[mpc]\nslack = 1\n", r"mpc\.slack = 1 is an integer"),
        ('[mpc]\nrho = "big"\n', r'mpc\.rho = "big" is a string; MPCConfig\.rho must be a finite'),
        ("[mpc]\nrho = true\n", r"mpc\.rho = true is a boolean"),
        ("[mpc]\nrho = nan\n", r"mpc\.rho = nan is not finite"),
        (
            "[mpc]\nmax_iter_warm = 2.5\n",
            r'max_iter_warm = 2\.5 is a float; .* an integer or "none"',
        ),
        (
            "processes = 2.5\n",
            r"processes = 2\.5 is a float; Scenario1Config\.processes must be "
            "an integer",
        ),
        ("processes = 2.0\n", r"processes = 2\.0 is a float"),
        ("processes = true\n", r"processes = true is a boolean"),
        ('T = "20"\n', r'T = "20" is a string.*Write 20, without quotes'),
        ("x0 = [-5.0, nan, 0.0, 0.0]\n", r"x0\[1\] = nan is not finite; Scenario1Config\.x0\[1\]"),
        ("x0 = [-5.0, 0.0]\n", r"x0 = \[-5\.0, 0\.0\] has 2 values; .*array of 4 values"),
        ("goal = 5.0\n", r"goal = 5\.0 is a float; .*an array of 2 values"),
        ("delta = inf\n", r"delta = inf is not finite"),
        ('split = [1, 2, "3"]\n', r'split\[2\] = "3" is a string'),
        (
            'predictor = "gpt"\n',
            r'predictor = "gpt" is not a known choice; .*"social_lstm", '
            r'"lstm", "cv"',
        ),
        ('solver = "cplex"\n', r'solver = "cplex" is not a known choice'),
        ("mpc = 3\n", r"mpc = 3 is an integer; MPCConfig must be a table"),
        ("seed = 1979-05-27\n", r"seed = .* is a TOML date; .* an integer"),
    ],
)
def test_values_are_typed_at_the_boundary(text, match, tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match) as e:
        configfile.load(Scenario1Config, path)
    assert str(e.value).startswith(f"{path}: "), e.value


@pytest.mark.parametrize(
    "cls, text, match",
    [
        (SweepConfig, "horizons = [5, 2.5]\n", r"horizons\[1\] = 2\.5 is a float"),
        (SweepConfig, 'deltas = ["0.1"]\n', r'deltas\[0\] = "0\.1" is a string'),
        (SweepConfig, '[scenario.mpc]\nslack = "no"\n', r'scenario\.mpc\.slack = "no"'),
        (ShiftConfig, "[[levels]]\nspeed = 1.0\n", r"levels\[0\] lacks the key\(s\) name"),
        (
            ShiftConfig,
            '[[levels]]\nname = "a"\nnum_agents = 1.5\n',
            r"levels\[0\]\.num_agents = 1\.5 is a float",
        ),
        (
            Scenario2Config,
            "recordings_path = 3\n",
            r"recordings_path = 3 is an integer; .*a string "
            r'\(in quotes\) or "none"',
        ),
    ],
)
def test_nested_and_array_values_are_typed_by_their_key(cls, text, match, tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        configfile.load(cls, path)


def test_the_dataclass_checks_name_the_file(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[mpc]\nbox = [1.0, 0.0, 0.0, 1.0]\n")
    with pytest.raises(ValueError, match=rf"^{path}: MPCConfig\.box must be"):
        configfile.load(Scenario1Config, path)


def test_an_int_is_a_float_and_none_is_none(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('delta = 0.1\n[mpc]\nrho = 100\nmax_iter_warm = "none"\n')
    cfg = configfile.load(Scenario1Config, path)
    assert cfg.mpc.rho == 100.0 and type(cfg.mpc.rho) is float and cfg.mpc.max_iter_warm is None
