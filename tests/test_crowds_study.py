"""The closed-loop crowds study (issue #28): the peers' metrics of a run, each made to
fail and to pass; the protocol's robot as a planner config; padding and chunked scores;
the paired tests; the config, the command line and, where the forecasts are present, the
study end to end on a shortened protocol."""

import dataclasses
import math
import os
from pathlib import Path

import numpy as np
import pytest

from cpjax.data.crowds import CrowdEpisodes, CrowdProtocol, SceneTracks, random_tasks
from cpjax.data.trajectories import Trajectories
from cpjax.episodes.crowd_runs import crowd_mpc, pad_agents, peer_metrics, scene_box, width
from cpjax.episodes.metrics import Metrics
from cpjax.episodes.runner import BatchResult
from cpjax.planning.config import MPCConfig
from cpjax.results.schema import read
from cpjax.studies.config import CrowdsConfig
from cpjax.studies.crowds import CrowdsStudy, paired_runs, scene_seed
from cpjax.types import STATUS_DTYPE, Status

ROOT = Path(
    os.environ.get(
        "CPJAX_FORECASTS",
        Path(__file__).resolve().parents[2] / "shared/data/trajectronpp_forecasts",
    )
)
needs_data = pytest.mark.skipif(not ROOT.exists(), reason=f"forecasts not found at {ROOT}")
P = CrowdProtocol()
B, T, H, N = 2, 10, 3, 2
GOAL = np.array([[5.0, 0.0], [5.0, 0.0]])


def _episodes(peds: np.ndarray, present: np.ndarray) -> CrowdEpisodes:
    """B runs whose agents are at ``peds`` f[B, T, N, 2] at mission steps 0..T−1."""
    t0 = 1
    S = t0 + T + H
    pos = np.zeros((B, S, N, 2), np.float32)
    valid = np.zeros((B, S, N), bool)
    pos[:, t0 : t0 + T] = peds
    valid[:, t0 : t0 + T] = present
    agents = Trajectories(pos, valid, P.dt, t0)
    return CrowdEpisodes(
        agents,
        np.zeros((B, 3)),
        GOAL.copy(),
        np.zeros(B, np.int64),
        np.zeros((B, N), np.int64),
        T,
        H,
        "synthetic",
    )


def _path(arrive: int, stop: float = 0.0) -> np.ndarray:
    """x f64[B, T+1, 4]: the robot drives along y = 0 and is at the goal from step
    ``arrive`` on, ``stop`` m short of it."""
    x = np.zeros((B, T + 1, 4))
    xs = np.minimum(np.arange(T + 1) / arrive, 1.0) * (GOAL[0, 0] - stop)
    x[:, :, 0] = xs
    return x


def _result(x, fallback=None, slack=None, scores=None, C=None, mode="closed") -> BatchResult:
    scores = np.full((B, T, H), 0.1, np.float32) if scores is None else scores
    C = np.full((B, T, H), 0.5) if C is None else C
    return BatchResult(
        mode=mode,
        x=x,
        u=np.zeros((B, T, 2)),
        status=np.full((B, T), Status.SOLVED.value, STATUS_DTYPE),
        iterations=np.ones((B, T), np.int64),
        qp_iterations=np.ones((B, T), np.int64),
        slack=np.zeros((B, T)) if slack is None else slack,
        solve_time_s=np.zeros((B, T)),
        fallback=np.zeros((B, T), bool) if fallback is None else fallback,
        margin=np.ones((B, T)),
        margin_cont=np.ones((B, T)),
        cost=np.ones(B),
        goal_reached=np.ones(B, bool),
        scores=scores,
        covered=scores <= C,
        wall_s=0.0,
        eps=P.collision_distance,
        H=H,
        C_used=C,
    )


def _far():
    """Agents 50 m away at every step (never close)."""
    return np.full((B, T, N, 2), 50.0), np.ones((B, T, N), bool)


# --- the peers' metrics of a run -------------------------------------------------------


@pytest.mark.parametrize("delta, hits", [(-1e-4, True), (1e-4, False)])
def test_a_pedestrian_inside_the_collision_distance_collides_and_one_outside_does_not(delta, hits):
    x = _path(arrive=8)
    peds, present = _far()
    d = P.collision_distance + delta
    peds[0, 3, 1] = x[0, 3, :2] + [0.0, d]  # run 0, step 3, agent 1
    m = peer_metrics(_result(x), _episodes(peds, present), P)
    # the naive count: steps before the goal with a present agent closer than the distance
    g = m["goal_step"][0]
    naive = np.mean(
        [
            any(
                present[0, s, j]
                and np.linalg.norm(x[0, s, :2] - peds[0, s, j]) < P.collision_distance
                for j in range(N)
            )
            for s in range(g)
        ]
    )
    assert m["collision_fraction"][0] == pytest.approx(naive)
    assert (m["collision_fraction"][0] > 0) == hits
    assert m["collision_fraction"][1] == 0.0


def test_a_collision_after_the_goal_step_is_not_counted():
    x = _path(arrive=6)
    peds, present = _far()
    peds[0, 8, 0] = x[0, 8, :2]  # on the robot, after it arrived
    m = peer_metrics(_result(x), _episodes(peds, present), P)
    assert m["goal_step"][0] == 6 and m["collision_fraction"][0] == 0.0
    peds[0, 5, 0] = x[0, 5, :2]  # and one before it
    m = peer_metrics(_result(x), _episodes(peds, present), P)
    assert m["collision_fraction"][0] == pytest.approx(1 / 6)


@pytest.mark.parametrize("stop, reached", [(P.goal_tolerance - 0.01, True), (0.61, False)])
def test_the_goal_step_counts_within_the_tolerance_and_caps_at_the_limit(stop, reached):
    x = _path(arrive=6, stop=stop)
    m = peer_metrics(_result(x), _episodes(*_far()), P, offset=P.warmup)
    want = (6 if reached else T) + P.warmup  # on the peers' 100-step clock
    assert list(m["goal_step"]) == [want, want]
    assert list(m["reached"]) == [reached, reached]


def test_failed_solves_and_slack_before_the_goal_are_infeasible_steps():
    x = _path(arrive=6)
    fb = np.zeros((B, T), bool)
    slack = np.zeros((B, T))
    fb[0, 2] = True  # a fallback before the goal: counted
    slack[0, 4] = 0.01  # a plan that needed 1 cm of region slack: counted
    fb[0, 8] = True  # after the goal: not counted
    slack[1, 1] = 1e-4  # below the slack tolerance: not counted
    m = peer_metrics(_result(x, fallback=fb, slack=slack), _episodes(*_far()), P)
    np.testing.assert_allclose(m["infeasible_fraction"], [2 / 6, 0.0])


def test_miscoverage_counts_the_mission_cells_outside_their_radius():
    x = _path(arrive=6)
    scores = np.full((B, T, H), 0.1, np.float32)
    scores[0, 2, 1] = 0.6  # t = 2, κ = 2: outside its radius 0.5 (counted)
    scores[0, T - 1, 2] = 9.0  # t + κ > T: past the mission (not counted)
    scores[1, 0, 0] = 0.5  # on the boundary: a closed region holds it
    C = np.full((B, T, H), 0.5)
    m = peer_metrics(_result(x, scores=scores, C=C), _episodes(*_far()), P)
    cells = (np.arange(T)[:, None] + np.arange(1, H + 1)[None] <= T).sum()
    np.testing.assert_allclose(m["miscoverage"], [1 / cells, 0.0])
    C[0, 2, 1] = np.inf  # an infinite radius covers every score and is not counted
    m = peer_metrics(_result(x, scores=scores, C=C), _episodes(*_far()), P)
    np.testing.assert_allclose(m["miscoverage"], [0.0, 0.0])


def test_a_plan_scored_policys_miscoverage_counts_its_own_revealed_scores():
    x = _path(arrive=6)
    scores = np.full((B, T, H), 9.0, np.float32)  # position scores far outside: ignored
    C = np.full((B, T, H), 0.5)
    own = np.full((B, T, H), np.nan)  # the egocentric scores, NaN where not revealed
    own[:, :4, 0] = 0.1
    own[0, 1, 0] = 0.7  # outside its radius 0.5: a miss
    r = _result(x, scores=scores, C=C)
    r.policy_scores = own
    m = peer_metrics(r, _episodes(*_far()), P)
    np.testing.assert_allclose(m["miscoverage"], [1 / 4, 0.0])  # of the 4 revealed cells
    own[0, 1, 0] = 0.5  # on the boundary: covered
    np.testing.assert_allclose(peer_metrics(r, _episodes(*_far()), P)["miscoverage"], [0, 0])


def test_peer_metrics_refuses_an_open_loop_and_other_episodes():
    x = _path(arrive=6)
    with pytest.raises(ValueError, match="closed-loop"):
        peer_metrics(_result(x, mode="open"), _episodes(*_far()), P)
    short = _result(x).take(slice(0, 1))
    with pytest.raises(ValueError, match="pass the episodes"):
        peer_metrics(short, _episodes(*_far()), P)


# --- the robot, padding, paired tests ---------------------------------------------------


def test_the_protocols_robot_turns_and_accelerates_within_the_unicycles_limits():
    mpc = crowd_mpc(MPCConfig(), P, (-10.0, 10.0, -10.0, 10.0))
    assert mpc.dt == P.dt and mpc.eps == P.collision_distance
    assert (mpc.v_min, mpc.v_max) == (P.v_min, P.v_max)
    # the bicycle's largest turn rate at full speed is the unicycle's
    assert P.v_max * math.tan(mpc.phi_max) / mpc.length == pytest.approx(P.w_max)
    assert mpc.v_min + mpc.a_max * mpc.dt == pytest.approx(mpc.v_max)
    with pytest.raises(ValueError, match="goal tolerance"):
        crowd_mpc(MPCConfig(r_goal=0.5), P, (-10.0, 10.0, -10.0, 10.0))


def test_the_box_holds_the_tracks_and_the_tasks():
    tracks = _tracks()
    box = scene_box(tracks, np.array([[30.0, -4.0]]), margin=1.0)
    xy = tracks.pos[tracks.present]
    assert box[0] == pytest.approx(xy[:, 0].min() - 1) and box[1] == 31.0
    assert box[2] == -5.0 and box[3] == pytest.approx(xy[:, 1].max() + 1)


def test_padding_adds_agents_that_are_never_valid():
    peds, present = _far()
    ep = _episodes(peds, present)
    wide = pad_agents(ep, 5)
    assert wide.agents.num_agents == 5 and not wide.agents.valid[:, :, N:].any()
    assert (wide.ped_ids[:, N:] == -1).all()
    np.testing.assert_array_equal(wide.agents.pos[:, :, :N], ep.agents.pos)
    assert pad_agents(ep, N) is ep and width(17) == 32 and width(16) == 16
    with pytest.raises(ValueError):
        pad_agents(ep, N - 1)


def test_paired_runs_count_the_discordant_runs():
    ref = {"violated": [1, 0, 0, 0], "collided": [0, 0, 0, 0], "reached": [1, 1, 1, 1]}
    oth = {"violated": [0, 1, 1, 1], "collided": [0, 0, 0, 0], "reached": [1, 1, 1, 0]}
    p = paired_runs(ref, oth)
    assert (p["violated"]["only_policy"], p["violated"]["only_reference"]) == (3, 1)
    assert p["violated"]["p_value"] == pytest.approx(0.625)
    assert p["collided"]["p_value"] == 1.0
    assert p["reached"]["only_reference"] == 1
    with pytest.raises(ValueError, match="same runs"):
        paired_runs(ref, {k: v[:3] for k, v in oth.items()})


def test_each_scene_draws_its_own_stream():
    assert scene_seed(0, "eth") == scene_seed(0, "eth")
    assert len({scene_seed(s, c) for s in (0, 1) for c in ("eth", "hotel", "zara1")}) == 6


def _tracks() -> SceneTracks:
    """Four pedestrians walking across a 20 m × 10 m square for 200 steps."""
    S, Pn = 200, 4
    pos = np.zeros((S, Pn, 2))
    xs = np.linspace(0.0, 20.0, S)
    for j in range(Pn):
        pos[:, j, 0] = xs if j % 2 == 0 else 20.0 - xs
        pos[:, j, 1] = 2.5 * j
    present = np.ones((S, Pn), bool)
    row = np.full((S, Pn), -1, np.int64)
    return SceneTracks(pos, present, np.arange(Pn), row, row.copy(), "synthetic", P.dt)


def test_random_tasks_keep_their_distance_below_the_reach():
    tracks = _tracks()
    free = random_tasks(tracks, 40, seed=3, steps=50)
    d_free = [math.dist(t.start[:2], t.goal) for t in free]
    assert max(d_free) > 8.0  # without the cap, far goals are drawn
    capped = random_tasks(tracks, 40, seed=3, steps=50, max_distance=8.0)
    d = [math.dist(t.start[:2], t.goal) for t in capped]
    assert 5.0 <= min(d) and max(d) <= 8.0
    with pytest.raises(ValueError, match="max_distance"):
        random_tasks(tracks, 1, seed=3, steps=50, max_distance=4.0)


# --- the config and the command line ---------------------------------------------------


def test_the_config_refuses_unknown_policies_and_scenes_and_round_trips(tmp_path):
    from cpjax import configfile

    with pytest.raises(ValueError, match="policies"):
        CrowdsConfig(policies=("ecp",))
    with pytest.raises(ValueError, match="online_delta"):
        CrowdsConfig(online_delta=1.5)
    with pytest.raises(ValueError, match="online_window"):
        CrowdsConfig(online_window=0)
    with pytest.raises(ValueError, match="plan_steps"):
        CrowdsConfig(plan_steps=0)
    with pytest.raises(ValueError, match="controller_eta"):
        CrowdsConfig(controller_eta=0.0)
    with pytest.raises(ValueError, match="scenes"):
        CrowdsConfig(scenes=("univ",))
    with pytest.raises(ValueError, match="episodes"):
        CrowdsConfig(episodes=-1)
    cfg = CrowdsConfig.quick("some/folder")
    assert cfg.T == P.steps - P.warmup and cfg.H == P.horizon
    f = tmp_path / "c.toml"
    f.write_text(configfile.dumps(cfg))
    assert configfile.load(CrowdsConfig, f) == cfg


def test_the_study_needs_the_data_path(tmp_path, capsys):
    from cpjax.cli import main

    with pytest.raises(ValueError, match="--data"):
        CrowdsStudy(CrowdsConfig()).run(tmp_path / "out", tmp_path / "cache", progress=False)
    assert main(["reproduce", "crowds", "--quick", "--out", str(tmp_path / "o")]) == 2
    assert "--data" in capsys.readouterr().err
    assert main(["reproduce", "scenario1", "--data", "x", "--out", str(tmp_path / "p")]) == 2
    assert "crowds study" in capsys.readouterr().err


# --- with the forecasts -----------------------------------------------------------------


@needs_data
def test_chunked_padded_scores_are_the_scores_of_the_whole_batch():
    from cpjax.conformal import calibration_scores
    from cpjax.data.crowds import calibration_tasks, crowd_episodes, load_forecasts, scene_tracks
    from cpjax.episodes.crowd_runs import scene_scores
    from cpjax.predictors.external import ExternalForecasts

    fc = load_forecasts(ROOT, "zara1")
    tracks = scene_tracks(fc)
    tasks = calibration_tasks(tracks, 200, 5, 4, stride=17)
    ep = crowd_episodes(tracks, tasks, 5, 4)
    R, _ = calibration_scores(ExternalForecasts.for_episodes(fc, ep, tracks), ep.agents, 5, 4)
    np.testing.assert_array_equal(scene_scores(fc, tracks, tasks, 5, 4, chunk=3), np.asarray(R))


@needs_data
@pytest.mark.slow  # about 30 s on 2 cores (the SQP compiles for each shape)
def test_the_study_runs_the_protocol_and_at_scale_and_resumes(tmp_path):
    from cpjax.io import read_jsonl
    from cpjax.report.html import write_report

    short = dataclasses.replace(P, steps=25, horizon=6, start_frames=(100, 200))
    cfg = CrowdsConfig(
        forecasts=str(ROOT),
        scenes=("zara1",),
        calibration_scenes=("eth", "hotel", "zara1"),
        protocol=short,
        episodes=3,
        min_distance=1.0,  # a 10-step mission reaches 0.75 · 0.8 m/s · 4 s = 2.4 m
        chunk=50,
        cal_stride=10,
        processes=1,
    )
    out = tmp_path / "crowds"
    doc = CrowdsStudy(cfg).run(out, tmp_path / "cache", progress=False)
    rows = read_jsonl(out / "cells.jsonl")
    assert [(r["part"], r["policy"]) for r in rows] == [
        (part, name) for part in ("protocol", "scale") for name in cfg.policies
    ]
    assert cfg.policies == ("bonferroni", "joint", "aci", "egocentric", "controller")
    assert doc["calibration"]["zara1"].keys() == {"eth", "hotel"}  # never the test scene
    proto = rows[0]["protocol_runs"]
    assert [r["frame"] for r in proto] == [100 + P.warmup, 200 + P.warmup]
    for r in rows:
        m = Metrics.from_json(r["summary"])
        assert m.episodes == r["runs"] and m.verdict.text
        assert r["peers"]["goal_reached"] == sum(r["per_run"]["reached"])
        assert m.violations.count == sum(r["per_run"]["violated"])
    cells = read(doc).cells  # the schema's cells: the policy and the planner named apart
    assert [(c.keys["part"], c.keys["policy"], c.keys["planner"]) for c in cells] == [
        (r["part"], r["policy"], "sqp") for r in rows
    ]
    assert {f"scale/zara1/{n}" for n in cfg.policies[1:]} <= doc["paired"].keys()
    text = (out / "table.md").read_text()
    assert text.count("| zara1 | 100 |") == len(cfg.policies) and "At scale" in text
    npz = sorted((out / "episodes").glob("*.npz"))
    assert len(npz) == len(rows) and len(doc["records"]) == len(rows)
    assert len(list((out / "episodes").glob("part-protocol*.png"))) == 2  # the reference's
    assert len(list((out / "episodes").glob("*.gif"))) == 1  # the first policy's worst run
    again = CrowdsStudy(cfg).run(out, tmp_path / "cache", progress=False)
    assert again["cells_computed_this_run"] == 0
    assert write_report(out).exists()
    # a run interrupted after its cells, before metrics.json: the resumed run reads the
    # cells back, lists their records from cells.jsonl, and the report accepts them
    (out / "metrics.json").unlink()
    resumed = CrowdsStudy(cfg).run(out, tmp_path / "cache", progress=False)
    assert resumed["cells_computed_this_run"] == 0
    assert resumed["records"] == doc["records"]
    assert all(r["record"]["digest"] in doc["records"].values() for r in rows)
    assert write_report(out).exists()


def test_the_studys_region_policies_are_the_named_ones_at_the_tables_level():
    from cpjax.conformal import table_from_scores
    from cpjax.episodes.crowd_policies import ConformalController, EgocentricACI
    from cpjax.episodes.policies import AdaptiveACI, FixedTable, check_policy
    from cpjax.studies.crowds import CrowdCalibration, joint_regions

    rng = np.random.default_rng(3)
    R = rng.gamma(2.0, 0.3, (400, 10, 3)) * np.arange(1, 4)
    table = table_from_scores(R, 0.2, 10)
    cal = CrowdCalibration(
        table, tables={"zara1": table}, cal_scores={"zara1": R},
        joint={"zara1": joint_regions(R, 0.2, 0)},
    )  # fmt: skip
    short = dataclasses.replace(P, steps=25, horizon=3)
    study = CrowdsStudy(CrowdsConfig(protocol=short))
    kinds = {
        "bonferroni": FixedTable,
        "joint": FixedTable,
        "aci": AdaptiveACI,
        "egocentric": EgocentricACI,
        "controller": ConformalController,
    }
    pols = {n: study._policy(n, "zara1", cal) for n in kinds}
    for n, pol in pols.items():
        assert isinstance(pol, kinds[n]) and check_policy(pol, table) is pol
    assert pols["joint"].table.joint and pols["joint"].table.delta == 0.2
    assert np.isfinite(pols["joint"].table.C).all()
    assert getattr(pols["egocentric"], "needs_plans", False)
    assert not getattr(pols["aci"], "needs_plans", False)
    # at the table's level the online policies start at its radii at t = 0
    for n in ("aci", "egocentric", "controller"):
        C0, _ = pols[n].radii(pols[n].init(2), 0)
        np.testing.assert_allclose(C0, np.broadcast_to(table.C[0], (2, 3)), rtol=1e-12)
    # another level moves them: a per-region 0.2 is far below the table's δ/T radii
    other = CrowdsStudy(CrowdsConfig(protocol=short, online_delta=0.2, online_window=100))
    C0, _ = other._policy("aci", "zara1", cal).radii(other._policy("aci", "zara1", cal).init(1), 0)
    assert (C0[0] < table.C[0]).all()
    # the peers' radius where the quantile is infinite grows with κ (speed · κΔ), and
    # their levels are clipped
    peers = CrowdsConfig(protocol=short, online_infinite_speed=0.5, online_clip=True)
    for n in ("aci", "egocentric"):
        pol = CrowdsStudy(peers)._policy(n, "zara1", cal)
        bound = 0.5 * short.dt * np.arange(1, 4)
        np.testing.assert_allclose(pol.describe()["infinite_radius"], bound)
        assert pol.describe()["clip_levels"] is True
        state = pol.init(2)
        C0, _ = pol.radii(state, 0)  # finite quantiles are kept
        np.testing.assert_allclose(C0, np.broadcast_to(table.C[0], (2, 3)), rtol=1e-12)
        low = state._replace(aci=state.aci._replace(alpha=np.array([[0.0, 0.5, 0.0]] * 2)))
        C, _ = pol.radii(low, 0)  # α ≤ 0: the bound, not the table's largest radius
        np.testing.assert_allclose(C[:, [0, 2]], np.broadcast_to(bound[[0, 2]], (2, 2)))
        assert C[0, 1] < table.C[0, 1]
    from cpjax.studies.crowds import cell_fields

    d = cell_fields(CrowdsConfig(), "protocol")  # the defaults keep the ids before them
    assert "online_infinite_speed" not in d and "online_clip" not in d
    assert cell_fields(peers, "protocol")["online_infinite_speed"] == 0.5
    with pytest.raises(ValueError, match="online_infinite_speed"):
        CrowdsConfig(online_infinite_speed=0.0)
    with pytest.raises(ValueError, match="online_clip"):
        CrowdsConfig(online_clip="yes")


def test_the_crowd_predictor_is_named_and_a_wrong_one_refused():
    from cpjax.episodes.crowd_runs import crowd_predictor
    from cpjax.predictors import ConstantVelocity

    assert isinstance(crowd_predictor("cv", None, None, None), ConstantVelocity)
    with pytest.raises(ValueError, match=r"predictor must be one of \('trajectron\+\+', 'cv', 'ls"):
        crowd_predictor("transformer", None, None, None)
    with pytest.raises(ValueError, match="window_forecasts"):  # an LSTM needs its forecasts
        crowd_predictor("lstm", None, _episodes(*_far()), None)
    with pytest.raises(ValueError, match="predictor"):
        CrowdsConfig(predictor="transformer")
    # the default predictor leaves the cells' ids as they were before the option
    from cpjax.studies.crowds import cell_fields

    assert "predictor" not in cell_fields(CrowdsConfig(), "protocol")
    cv = cell_fields(CrowdsConfig(predictor="cv"), "protocol")
    assert cv["predictor"] == "cv" and cv["history"] == "observed"  # new ids since 2026-12-22


def _cv_loop(ep, velocity_from, Tm, Hm):
    """f64[K, Tm, Hm]: constant velocity's scores of the runs ``ep`` by a Python loop,
    each pedestrian's velocity from the runs ``velocity_from`` (the same runs, maybe
    with the first step shown; matched by pedestrian id), and how many of the scored
    forecasts had a velocity there but not in ``ep`` (newcomers)."""
    pos, valid, t0 = np.asarray(ep.agents.pos, np.float64), ep.agents.valid, ep.agents.t0
    pv, vv = np.asarray(velocity_from.agents.pos, np.float64), velocity_from.agents.valid
    K = pos.shape[0]
    R = np.zeros((K, Tm, Hm))
    newcomers = 0
    for k in range(K):
        for t in range(Tm):
            s = t0 + t
            for kap in range(1, Hm + 1):
                for j in range(pos.shape[2]):
                    if not (valid[k, s, j] and valid[k, s + kap, j]):
                        continue
                    i = int(np.flatnonzero(velocity_from.ped_ids[k] == ep.ped_ids[k, j])[0])
                    seen = vv[k, s - 1, i]
                    newcomers += bool(seen and not valid[k, s - 1, j])
                    v = pv[k, s, i] - pv[k, s - 1, i] if seen else 0.0
                    guess = pos[k, s, j] + kap * v
                    err = float(np.linalg.norm(pos[k, s + kap, j] - guess))
                    R[k, t, kap - 1] = max(R[k, t, kap - 1], err)
    return R, newcomers


@needs_data
def test_constant_velocity_scores_of_crowd_runs_are_a_python_loops():
    from cpjax.data.crowds import (
        HISTORY,
        calibration_tasks,
        crowd_episodes,
        load_forecasts,
        scene_tracks,
    )
    from cpjax.episodes.crowd_runs import scene_scores
    from cpjax.predictors import ConstantVelocity
    from cpjax.predictors.windowed import window_forecasts

    fc = load_forecasts(ROOT, "zara1")
    tracks = scene_tracks(fc)
    Tm, Hm = 4, 3
    tasks = calibration_tasks(tracks, 300, Tm, Hm, stride=41)[:4]
    ep = crowd_episodes(tracks, tasks, Tm, Hm)
    # on what the runs show (constant velocity without forecasts of the scene)
    R = scene_scores(fc, tracks, tasks, Tm, Hm, chunk=3, predictor="cv")
    ref, none = _cv_loop(ep, ep, Tm, Hm)
    np.testing.assert_allclose(R, ref, atol=2e-5)
    assert none == 0 and R.max() > 0.05  # pedestrians turn: CV is not exact
    # the study's constant velocity sees every observation of its window, a pedestrian's
    # first one too (the runs hide it): the velocity from the same runs, first step shown
    sf = window_forecasts(ConstantVelocity(), tracks, HISTORY, Hm, history="observed")
    R_obs = scene_scores(fc, tracks, tasks, Tm, Hm, chunk=3, predictor="cv", forecasts=sf)
    shown = crowd_episodes(tracks, tasks, Tm, Hm, first_step="shown")
    ref_obs, newcomers = _cv_loop(ep, shown, Tm, Hm)
    np.testing.assert_allclose(R_obs, ref_obs, atol=2e-5)
    assert newcomers > 0 and not np.allclose(R_obs, R)  # the first step matters here


@needs_data
def test_the_calibration_is_cached_by_its_inputs_and_a_damaged_file_remade(tmp_path, monkeypatch):
    import cpjax.episodes.crowd_runs as runs
    import cpjax.studies.crowds as crowds
    from cpjax.data.crowds import load_forecasts, scene_tracks
    from cpjax.studies.cache import StudyCache
    from cpjax.studies.crowds import CrowdData

    short = dataclasses.replace(P, steps=25, horizon=4, start_frames=(100,))
    cfg = CrowdsConfig(
        forecasts=str(ROOT), scenes=("zara1", "hotel"),
        calibration_scenes=("eth", "hotel", "zara1"), protocol=short, cal_stride=25,
        chunk=50, delta=0.2,
    )  # fmt: skip
    fcs = {s: load_forecasts(ROOT, s) for s in cfg.calibration_scenes}
    tracks = {s: scene_tracks(f) for s, f in fcs.items()}
    study = CrowdsStudy(cfg)
    fresh = study.calibrate(None, CrowdData(fcs, tracks))  # no cache: nothing written
    cache = StudyCache(tmp_path)
    data = CrowdData(fcs, tracks, cache)
    first = study.calibrate(None, data)
    files = sorted((tmp_path / "crowds_calibration").glob("*.npz"))
    assert len(files) == 3 + 2  # one score file per calibration scene, one joint per scene

    def same(a, b):
        for s in cfg.scenes:
            np.testing.assert_array_equal(a.cal_scores[s], b.cal_scores[s])
            np.testing.assert_array_equal(a.tables[s].C, b.tables[s].C)
            assert a.joint[s].to_dict() == b.joint[s].to_dict()  # C and every scalar
            assert a.joint[s].joint and b.joint[s].joint and a.sources[s] == b.sources[s]

    same(first, fresh)

    def refuse(*a, **k):
        raise AssertionError("recomputed a cached calibration")

    monkeypatch.setattr(runs, "scene_scores", refuse)
    monkeypatch.setattr(crowds, "joint_regions", refuse)
    same(study.calibrate(None, data), fresh)  # read back, nothing recomputed
    # other forecasts of one scene are another key: its scores are computed again
    moved = dict(fcs, eth=dataclasses.replace(fcs["eth"], pred=fcs["eth"].pred + 0.5))
    with pytest.raises(AssertionError, match="recomputed"):
        study.calibrate(None, CrowdData(moved, tracks, cache))
    with pytest.raises(AssertionError, match="recomputed"):  # another stride: another key
        CrowdsStudy(dataclasses.replace(cfg, cal_stride=30)).calibrate(None, data)
    monkeypatch.undo()
    files[0].write_bytes(files[0].read_bytes()[:100])  # a truncated copy
    with pytest.warns(UserWarning, match="not a readable .npz"):
        same(study.calibrate(None, data), fresh)
    same(study.calibrate(None, data), fresh)  # and replaced


def test_the_tables_header_names_the_settings_and_the_cells_read_back():
    from cpjax.studies.crowds import _read_back_words, _settings_words

    assert _settings_words(CrowdsConfig()) == ""  # the defaults: the header as before
    mpc = dataclasses.replace(CrowdsConfig().mpc, w_goal_path=1.0)
    peers = CrowdsConfig(
        mpc=mpc, online_delta=0.2, online_window=15, aci_gamma=0.05,
        online_infinite_speed=0.5, online_clip=True,
    )  # fmt: skip
    words = _settings_words(peers)
    for part in ("1 × Σ_(k<12)", "target 0.2 per region over windows of 15", "γ = 0.05",
                 "0.5 m/s · κΔ", "clipped to [0, 1]"):  # fmt: skip
        assert part in words, (part, words)
    cells = [{"wall_s": 10.0}, {"wall_s": 5.5}]
    assert _read_back_words(cells, 2) == ""
    assert "1 of 2 cells read back" in _read_back_words(cells, 1)
    assert "took 16 s" in _read_back_words(cells, 1)
