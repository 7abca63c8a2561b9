"""Safety metrics that can fail: the continuous margin, the typed verdict, and runs built
so that the regions are wrong.

Every metric here is checked against an independent computation (dense sampling of the
interval, a plain loop, Clopper–Pearson by scipy) and in a case that must make it fail.
"""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import binomtest

from cpjax.conformal import table_from_scores
from cpjax.data import Trajectories
from cpjax.episodes import run_episodes
from cpjax.episodes.metrics import summarize
from cpjax.episodes.safety import (
    SAFETY_DISTANCE,
    Verdict,
    continuous_margin,
    episodes_to_certify,
    one_sided_upper,
    safety_verdict,
    sample_margin,
    segment_min_distance,
)
from cpjax.planning import MPCConfig
from cpjax.predictors import ConstantVelocity
from cpjax.predictors.base import Predictor

T = 8
DT = 0.25
CFG = MPCConfig(max_iter=15, dt=DT, slack=True, rho=1e4, eps=SAFETY_DISTANCE)
X0 = np.array([-3.0, 0.0, 0.0, 0.0])
GOAL = np.array([3.0, 0.0])


# ---------------------------------------------------------------------- margins


def test_segment_minimum_matches_dense_sampling():
    rng = np.random.default_rng(0)
    d0 = rng.normal(size=(500, 2)) * 2
    d1 = rng.normal(size=(500, 2)) * 2
    d1[:20] = d0[:20]  # no relative motion
    got = segment_min_distance(d0, d1)
    s = np.linspace(0, 1, 20001)[:, None, None]
    dense = np.linalg.norm(d0 + s * (d1 - d0), axis=-1).min(axis=0)
    # the closed form is never above dense sampling, and at most a grid step below it
    assert np.all(got <= dense + 1e-12)
    np.testing.assert_allclose(got, dense, atol=5e-4)


def test_continuous_margin_equals_a_plain_loop_over_intervals_and_agents():
    rng = np.random.default_rng(1)
    B, N = 3, 4
    p = rng.normal(size=(B, T + 1, 2))
    Y = rng.normal(size=(B, T + 1, N, 2))
    present = rng.random((B, T + 1, N)) > 0.2
    got = continuous_margin(p, Y, present, 0.5)
    s = np.linspace(0, 1, 4001)
    for b in range(B):
        for k in range(T):
            best = np.inf
            for j in range(N):
                a, c = present[b, k, j], present[b, k + 1, j]
                if a and c:
                    path = (p[b, k] - Y[b, k, j]) + s[:, None] * (
                        (p[b, k + 1] - Y[b, k + 1, j]) - (p[b, k] - Y[b, k, j])
                    )
                    best = min(best, np.linalg.norm(path, axis=-1).min())
                elif a:
                    best = min(best, np.linalg.norm(p[b, k] - Y[b, k, j]))
                elif c:
                    best = min(best, np.linalg.norm(p[b, k + 1] - Y[b, k + 1, j]))
            assert got[b, k] == pytest.approx(best - 0.5, abs=2e-3)
    # never above the sample-time margin at the interval's end
    assert np.all(got <= sample_margin(p[:, 1:], Y[:, 1:], present[:, 1:], 0.5) + 1e-12)


def test_a_pedestrian_crossing_between_samples_is_caught_only_by_the_continuous_margin():
    # the robot moves 0.5 m along x in one step; a pedestrian crosses its path, 1 m away
    # at both samples, and is where the robot is half way through the step
    p = np.array([[[0.0, 0.0], [0.5, 0.0]]])  # [B=1, 2, 2]
    Y = np.array([[[[0.25, 1.0]], [[0.25, -1.0]]]])  # [B=1, 2, N=1, 2]
    present = np.ones((1, 2, 1), bool)
    cont = continuous_margin(p, Y, present, SAFETY_DISTANCE)
    samp = sample_margin(p[:, 1:], Y[:, 1:], present[:, 1:], SAFETY_DISTANCE)
    assert samp[0, 0] == pytest.approx(np.hypot(0.25, 1.0) - SAFETY_DISTANCE)
    assert samp[0, 0] > 0  # the sample-time margin misses it
    assert cont[0, 0] == pytest.approx(-SAFETY_DISTANCE)  # they meet at s = 1/2


def test_the_runner_counts_a_crossing_between_samples_as_a_violation():
    """A real episode: a fast pedestrian crosses the robot's straight path between two
    samples. The planner never sees it (its region is far away), the sample-time margin
    misses it, and the continuous margin, which the violation count uses, catches it."""
    cfg = dataclasses.replace(CFG, slack=True)
    # plan once without agents to learn where the robot is at each step
    far = _recording(np.array([[[0.0, 9.0]]]), 1)
    free = run_episodes(cfg, ConstantVelocity(), _table(0.0), far, X0, GOAL, mode="open")
    xs = free.x[0, :, :2]
    k = int(np.argmax(xs[:, 0] > 0.0))  # first step past x = 0
    mid = 0.5 * (xs[k - 1] + xs[k])
    # the pedestrian: 1.2 m on one side at sample k-1, 1.2 m on the other at sample k,
    # passing through the robot's mid-interval position
    S = 2 + T + 1
    ped = np.zeros((S, 1, 2))
    steps = np.arange(S) - 2  # mission step of each recording step
    ped[:, 0, 0] = mid[0]
    ped[:, 0, 1] = mid[1] + 2.4 * (0.5 - (steps - (k - 1)))  # y: +1.2 at k-1, -1.2 at k
    ep = Trajectories(ped[None].astype(np.float32), dt=DT, t0=2)
    r = run_episodes(cfg, _Offset((0.0, 30.0)), _table(0.0), ep, X0, GOAL, mode="open")
    np.testing.assert_allclose(r.x, free.x, atol=1e-5)  # the planner did not react
    assert not r.violated_at_samples[0]
    assert r.violated[0]
    assert r.margin_cont[0, k - 1] < 0 <= r.margin[0].min()
    m = summarize(r, _table(0.0))
    assert m.violations.count == 1 and m.violations_at_samples.count == 0


# ---------------------------------------------------------------------- ε validation


@pytest.mark.parametrize("eps", [float("nan"), -0.1, float("inf"), np.float32("nan")])
def test_bad_safety_distance_is_rejected(eps):
    with pytest.raises(ValueError, match="eps"):
        MPCConfig(eps=eps)


def test_dropping_eps_from_the_margin_is_noticed():
    """A near-miss: the robot passes 0.4 m from a pedestrian's centre, inside ε = 0.5."""
    p = np.array([[[0.0, 0.0], [0.5, 0.0]]])
    Y = np.array([[[[0.5, 0.4]], [[0.5, 0.4]]]])
    present = np.ones((1, 2, 1), bool)
    assert sample_margin(p[:, 1:], Y[:, 1:], present[:, 1:], 0.5)[0, 0] == pytest.approx(-0.1)
    assert continuous_margin(p, Y, present, 0.5)[0, 0] == pytest.approx(-0.1)


# ---------------------------------------------------------------------- verdict rules


def _verdict(**kw):
    B = kw.pop("B", 200)
    base = dict(
        mode="closed",
        delta=0.05,
        eps=0.5,
        violated=np.zeros(B, bool),
        covered_event=np.ones(B, bool),
        guaranteed=0.95,
        regions_used=np.full(10, 0.4),
        margin=np.full((B, 5), 0.3),
        fallback_episodes=np.zeros(B, bool),
        slack_episodes=np.zeros(B, bool),
    )
    base.update(kw)
    return safety_verdict(**base)


def test_verdict_held_only_when_every_premise_holds():
    v = _verdict()
    assert v.value is Verdict.HELD and v.reasons == ()
    assert all(n == 0 for n in v.premises.values())
    assert v.certification["certified_rate_le_delta"]
    assert _verdict(planner_safety="continuous").value is Verdict.HELD


@pytest.mark.parametrize(
    "change, premise, count, value",
    [
        # the measurement stands, the theorem does not cover it: CERTIFIED
        (dict(fallback_episodes=np.arange(200) < 7), "no_fallback", 7, Verdict.CERTIFIED),
        (dict(slack_episodes=np.arange(200) < 44), "no_slack", 44, Verdict.CERTIFIED),
        (dict(guaranteed=None), "guarantee_defined", 200, Verdict.CERTIFIED),
        (dict(planner_eps=0.0), "planner_eps_matches", 200, Verdict.CERTIFIED),
        (dict(L=0.5), "lipschitz", 200, Verdict.CERTIFIED),
        (dict(planner_safety="samples"), "continuous_time", 200, Verdict.CERTIFIED),
        # nothing is certified: NOT_ESTABLISHED
        (
            dict(regions_used=np.array([0.4, np.inf, np.inf])),
            "regions_finite",
            200,
            Verdict.NOT_ESTABLISHED,
        ),
        (
            dict(margin=np.where(np.arange(200)[:, None] < 3, np.nan, 0.3) * np.ones((200, 5))),
            "margins_finite",
            3,
            Verdict.NOT_ESTABLISHED,
        ),
        (dict(eps=0.0), "eps_positive", 200, Verdict.NOT_ESTABLISHED),
    ],
)
def test_a_broken_premise_is_named_with_its_count(change, premise, count, value):
    v = _verdict(**change)
    assert v.value is value
    assert v.premises[premise] == count
    assert sum(1 for n in v.premises.values() if n) == 1
    # one reason for the certificate (what it rests on, or what it lacked), one for the
    # premise, which names itself and its count
    assert len(v.reasons) == 2
    assert v.reasons[1].endswith(f"[premise {premise}: {count} of 200 episodes]")
    if value is Verdict.CERTIFIED:
        assert "certified by the measurement" in v.reasons[0]
        assert "not by the theorem" in v.reasons[0]
    assert v.value.value in v.line() and v.reasons[1] in v.line()


def test_a_sample_time_planner_names_the_motion_between_samples():
    v = _verdict(planner_safety="samples")
    assert "only at the sample times" in v.reasons[1]
    assert "not the motion between them" in v.reasons[1]
    assert v.to_dict()["planner_safety"] == "samples"
    assert _verdict(planner_safety=None).premises["continuous_time"] == 0
    with pytest.raises(ValueError, match="planner_safety"):
        _verdict(planner_safety="sometimes")


def test_too_few_episodes_are_not_established_and_say_how_many_are_needed():
    """10 clean episodes cannot certify rate ≤ 0.05 (59 are needed), whatever the
    premises: NOT_ESTABLISHED, with the count and the one-sided upper bound."""
    v = _verdict(B=10)
    assert v.value is Verdict.NOT_ESTABLISHED
    upper = 1 - 0.05 ** (1 / 10)  # (1 − p)^10 = 0.05
    assert v.certification["upper_one_sided95"] == pytest.approx(upper)
    assert v.reasons == (
        "10 violation-free episodes of the 59 needed to certify rate ≤ δ = 0.05 "
        f"(one-sided 95 % upper bound {upper:.3g} > δ)",
    )
    assert "0.259" in v.reasons[0]
    # a broken premise does not lift it to CERTIFIED
    assert _verdict(B=10, slack_episodes=np.arange(10) < 1).value is Verdict.NOT_ESTABLISHED


@pytest.mark.parametrize(
    "before, after, start, end",
    [
        # episode count: 10 clean episodes, then 100
        (dict(B=10), dict(B=100), Verdict.NOT_ESTABLISHED, Verdict.HELD),
        # a premise: one slack episode
        (dict(), dict(slack_episodes=np.arange(200) < 1), Verdict.HELD, Verdict.CERTIFIED),
        # a premise: a planner that keeps the regions at the sample times only
        (dict(), dict(planner_safety="samples"), Verdict.HELD, Verdict.CERTIFIED),
        # violations: 5 of 200 (within δ, not certified), then 30 of 200
        (
            dict(violated=np.arange(200) < 5),
            dict(violated=np.arange(200) < 30),
            Verdict.NOT_ESTABLISHED,
            Verdict.VIOLATED,
        ),
        # violations refute a CERTIFIED run too
        (
            dict(slack_episodes=np.arange(200) < 1),
            dict(slack_episodes=np.arange(200) < 1, violated=np.arange(200) < 30),
            Verdict.CERTIFIED,
            Verdict.VIOLATED,
        ),
        # coverage: the event in 170 of 200 episodes against its guarantee of 0.95
        (dict(), dict(covered_event=np.arange(200) < 170), Verdict.HELD, Verdict.VIOLATED),
        # ε = 0: violations not measurable
        (dict(), dict(eps=0.0), Verdict.HELD, Verdict.NOT_ESTABLISHED),
        (
            dict(slack_episodes=np.arange(200) < 1),
            dict(slack_episodes=np.arange(200) < 1, eps=0.0),
            Verdict.CERTIFIED,
            Verdict.NOT_ESTABLISHED,
        ),
    ],
)
def test_each_verdict_appears_and_disappears_with_one_input(before, after, start, end):
    assert _verdict(**before).value is start
    assert _verdict(**after).value is end


def test_infinite_regions_are_counted_and_unmeasured_margins_never_certify():
    v = _verdict(regions_used=np.array([0.4, np.inf, np.inf]))
    assert v.infinite_regions == 2 and v.to_dict()["infinite_regions"] == 2
    # ε = 0: nothing violates by construction, and nothing is certified
    v = _verdict(eps=0.0)
    assert v.violations.count == 0 and not v.certification["certified_rate_le_delta"]
    assert v.reasons[0].endswith("violations were not measurable at ε = 0")
    # NaN margins are not violation-free episodes
    nan = np.where(np.arange(200)[:, None] < 3, np.nan, 0.3) * np.ones((200, 5))
    v = _verdict(margin=nan)
    assert v.certification["violation_free_episodes"] == 197
    assert not v.certification["certified_rate_le_delta"]
    assert v.reasons[0].endswith("violations were not measurable in 3 episodes")
    with pytest.raises(ValueError, match="eps"):
        _verdict(eps=float("nan"))
    with pytest.raises(ValueError, match="B = 0"):
        _verdict(B=0)


def test_too_many_violations_give_violated():
    # 30/200 = 0.15, lower bound ≈ 0.10 > δ = 0.05
    v = _verdict(violated=np.arange(200) < 30)
    assert v.value is Verdict.VIOLATED
    lo = binomtest(30, 200).proportion_ci(0.95, method="exact").low
    assert v.violations.ci95[0] == pytest.approx(lo, rel=1e-9) and lo > 0.05
    assert "violation rate" in v.reasons[0]
    # within noise: 14/200 = 0.07 > δ, but its interval reaches δ -> not refuted, and
    # its one-sided upper bound (0.107) is above δ -> not certified either
    v = _verdict(violated=np.arange(200) < 14)
    assert v.value is Verdict.NOT_ESTABLISHED
    assert "neither refuted" in v.reasons[0] and "nor certified" in v.reasons[0]
    # 1 of 200 is within δ and certified (upper bound 0.0235): HELD
    assert _verdict(violated=np.arange(200) < 1).value is Verdict.HELD


def test_coverage_below_its_guarantee_gives_violated_without_any_collision():
    v = _verdict(covered_event=np.arange(200) < 170)  # 0.85, upper ≈ 0.90 < 0.95
    assert v.value is Verdict.VIOLATED and v.violations.count == 0
    assert "regions failed" in v.reasons[0]
    # no guarantee, no judgement of the coverage figure: the certified rate stands, the
    # broken premise says no theorem covers it
    v = _verdict(covered_event=np.arange(200) < 170, guaranteed=None)
    assert v.value is Verdict.CERTIFIED
    assert "no theorem gives the coverage event a level" in v.reasons[1]


def test_certification_count_and_bound():
    assert episodes_to_certify(0.01) == 299 and episodes_to_certify(0.05) == 59
    for d in (0.01, 0.05, 0.1, 0.2):
        n = episodes_to_certify(d)
        assert one_sided_upper(0, n) <= d < one_sided_upper(0, n - 1)
    assert one_sided_upper(3, 100) == pytest.approx(
        binomtest(3, 100, alternative="less").proportion_ci(0.95, method="exact").high
    )
    v = _verdict(B=58)
    assert not v.certification["enough_episodes"]
    assert not v.certification["certified_rate_le_delta"]
    v = _verdict(B=59)
    assert v.certification["enough_episodes"] and v.certification["certified_rate_le_delta"]
    # enough violation-free episodes is not enough when some violate: the bound decides
    v = _verdict(B=100, violated=np.arange(100) < 3)
    assert v.certification["enough_episodes"] and not v.certification["certified_rate_le_delta"]
    v = _verdict(B=100, violated=np.arange(100) < 1)  # upper bound 0.0466 <= 0.05
    assert v.certification["certified_rate_le_delta"]


# ---------------------------------------------------------------------- runs that must fail


class _Offset(Predictor):
    """A deliberately wrong predictor: constant velocity moved by a fixed offset (m)."""

    name = "offset"

    def __init__(self, offset):
        self.offset = jnp.asarray(offset, jnp.float32)

    def predict(self, params, pos, valid, t, horizon):
        return ConstantVelocity().predict(params, pos, valid, t, horizon) + self.offset


def _table(C, delta=0.1):
    """A Bonferroni table at δ (0.1) from constant scores C (CV's exact calibration): its
    radii are C at every δ, so one run can be judged at two δ."""
    return table_from_scores(np.full((100, T, T), C), delta, T)  # K = 100 ≥ 79: finite


def _best(r) -> str:
    """The verdict of a clean, certified run: HELD, or CERTIFIED where the planner keeps
    the regions only at the sample times (a premise the theorem needs for the motion)."""
    return "CERTIFIED" if getattr(r, "safety", None) == "samples" else "HELD"


def _recording(agents: np.ndarray, B: int) -> Trajectories:
    """B copies of agent tracks f[S, N, 2] (t0 = 2)."""
    S = 2 + T + 1
    pos = np.broadcast_to(agents, (S,) + agents.shape[1:]).astype(np.float32)
    return Trajectories(np.repeat(pos[None], B, axis=0), dt=DT, t0=2)


def _head_on(B: int, seed: int) -> Trajectories:
    """Pedestrians walking along the robot's path towards it (1 m/s), a few cm off it."""
    rng = np.random.default_rng(seed)
    S = 2 + T + 1
    pos = np.zeros((B, S, 2, 2), np.float32)
    steps = (np.arange(S) - 2) * DT
    for b in range(B):
        for j, x_start in enumerate((2.0, 3.5)):
            y = rng.uniform(-0.1, 0.1)
            pos[b, :, j, 0] = x_start + rng.uniform(-0.2, 0.2) - 1.0 * steps
            pos[b, :, j, 1] = y
    return Trajectories(pos, dt=DT, t0=2)


@pytest.mark.parametrize("mode", ["open", "closed"])
def test_wrong_regions_with_agents_in_the_path_must_give_violated(mode):
    """Calibrated for a predictor that is exact (C = 0.05 m), then run with one that puts
    every pedestrian 8 m to the side: the planner drives straight into pedestrians that
    walk along its path. The violation rate must exceed δ and the verdict be VIOLATED for
    both reasons (violations and coverage)."""
    table = _table(0.05)
    ep = _head_on(20, seed=2)
    r = run_episodes(CFG, _Offset((0.0, 8.0)), table, ep, X0, GOAL, mode=mode)
    m = summarize(r, table)
    v = m.verdict
    assert m.violations.rate > table.delta
    assert m.violations.ci95[0] > table.delta
    assert m.violations_at_samples.count >= 1  # head-on: at the samples too
    assert r.margin_cont.min() < 0 and m.min_margin.continuous < 0
    assert m.coverage_event.count == 0
    assert v.value == "VIOLATED"
    assert any("violation rate" in x for x in v.reasons)
    assert any("regions failed" in x for x in v.reasons)


def test_wrong_regions_far_from_the_path_fail_on_coverage_alone():
    """Pedestrians far from the robot, mispredicted by 8 m: no collision can happen, but
    the coverage event fails, so the regions are refuted: VIOLATED."""
    table = _table(0.05)
    far = _recording(np.array([[[0.0, 6.0], [1.0, -6.0]]]), 15)
    r = run_episodes(CFG, _Offset((3.0, 0.0)), table, far, X0, GOAL, mode="closed")
    m = summarize(r, table)
    assert m.violations.count == 0
    assert m.coverage_event.count == 0
    assert m.verdict.value == "VIOLATED"


def test_correct_regions_on_the_same_scene_hold():
    """The control of the test above: the exact predictor on the same scene covers every
    region, no collision happens, every premise holds. 15 clean episodes do not certify
    rate ≤ δ = 0.1 (29 are needed): NOT_ESTABLISHED; judged at δ = 0.2 (14 needed, the
    same radii) they do: HELD."""
    table = _table(0.05)
    far = _recording(np.array([[[0.0, 6.0], [1.0, -6.0]]]), 15)
    r = run_episodes(CFG, ConstantVelocity(), table, far, X0, GOAL, mode="closed")
    m = summarize(r, table)
    assert m.coverage_event.count == 15 and m.violations.count == 0
    v = m.verdict
    assert v.value == "NOT_ESTABLISHED", v.reasons
    assert v.reasons[0].startswith("15 violation-free episodes of the 29 needed")
    broken = {k for k, n in v.premises.items() if n}
    assert broken == ({"continuous_time"} if _best(r) == "CERTIFIED" else set())
    m = summarize(r, _table(0.05, delta=0.2))
    assert m.verdict.value == _best(r), m.verdict.reasons


def test_exact_regions_can_still_be_tunnelled_between_samples():
    """Exact predictions and regions that all hold, pedestrians walking head-on along the
    robot's path: the sample-time planner (the paper's, ``safety="samples"``) keeps every
    sample-time margin ≥ 0 yet jumps across the pedestrians between two samples (1 m of
    relative motion per step against a 0.55 m radius). Only the continuous margin sees
    it, and the verdict is VIOLATED: the sample-time theorem held, the robot's safety
    did not."""
    table = _table(0.05)
    ep = _head_on(20, seed=2)
    cfg = dataclasses.replace(CFG, safety="samples")
    r = run_episodes(cfg, ConstantVelocity(), table, ep, X0, GOAL, mode="closed")
    m = summarize(r, table)
    assert m.coverage_event.count == 20  # the regions held
    assert m.violations_at_samples.count == 0
    assert m.min_margin.at_samples >= -CFG.feas_tol
    assert m.violations.ci95[0] > table.delta
    assert m.verdict.value == "VIOLATED"


@pytest.mark.parametrize("mode", ["closed", "open"])
def test_the_continuous_planner_does_not_tunnel(mode):
    """The same head-on crossings with the continuous-time planner (the default): the
    regions are kept over each whole interval between samples, so no chord crosses a
    pedestrian and no margin between the samples is negative."""
    table = _table(0.05)
    ep = _head_on(20, seed=2)
    assert CFG.safety == "continuous"
    r = run_episodes(CFG, ConstantVelocity(), table, ep, X0, GOAL, mode=mode)
    m = summarize(r, table)
    assert r.safety == "continuous"
    assert m.coverage_event.count == 20
    assert m.violations.count == 0
    assert r.margin_cont.min() >= -CFG.feas_tol
    assert r.goal_reached.all()
    samples = run_episodes(
        dataclasses.replace(CFG, safety="samples"),
        ConstantVelocity(),
        table,
        ep,
        X0,
        GOAL,
        mode=mode,
    )
    assert summarize(samples, table).violations.count >= 10  # the ablation tunnels


def test_a_run_with_fallbacks_is_not_established():
    """A goal the robot cannot reach in T steps: every solve fails and falls back."""
    table = _table(0.05)
    far = _recording(np.array([[[0.0, 6.0]]]), 3)
    cfg = dataclasses.replace(CFG, slack=False, max_iter=8, cold_restarts=())
    r = run_episodes(cfg, ConstantVelocity(), table, far, X0, np.array([9.5, 9.5]), mode="open")
    m = summarize(r, table)
    assert r.failed.all()
    v = m.verdict
    assert v.value == "NOT_ESTABLISHED"
    assert v.premises["no_fallback"] == 3


# ---------------------------------------------------------------------- runner-level checks


def test_each_controller_is_judged_on_its_own_theorem_event():
    """Break one one-step region (t = 3) in every episode while every C_{τ|0} holds: the
    closed loop (Theorem 3) must be VIOLATED, the open loop (Theorem 2) not."""
    table = _table(0.05, delta=0.2)  # 15 clean episodes certify rate ≤ 0.2
    far = _recording(np.array([[[0.0, 6.0], [1.0, -6.0]]]), 15)
    for mode in ("closed", "open"):
        r = run_episodes(CFG, ConstantVelocity(), table, far, X0, GOAL, mode=mode)
        assert summarize(r, table).verdict.value == _best(r)
        covered = r.covered.copy()
        covered[:, 3, 0] = False
        m = summarize(dataclasses.replace(r, covered=covered), table)
        expected = "VIOLATED" if mode == "closed" else _best(r)
        assert m.verdict.value == expected, (mode, m.verdict.reasons)


def test_slack_and_unmeasured_margins_reach_the_verdict_from_a_real_run():
    """A pedestrian standing 0.3 m from the robot's start: the first plan cannot keep
    ε + C from it (p_1 = p_0 at rest), so it uses slack, and the margin is negative at
    τ = 1; a second episode has no pedestrian at all (no margin can be measured)."""
    table = _table(0.05)
    S = 2 + T + 1
    pos = np.zeros((2, S, 1, 2), np.float32)
    pos[:, :, 0] = (-3.0, 0.3)
    valid = np.ones((2, S, 1), bool)
    valid[1] = False
    ep = Trajectories(pos, valid, DT, 2)
    r = run_episodes(CFG, ConstantVelocity(), table, ep, X0, GOAL, mode="closed")
    m = summarize(r, table)
    premises = m.verdict.premises
    assert premises["no_slack"] >= 1 and premises["margins_finite"] == 1
    assert m.episodes_with_slack.count >= 1
    assert m.violations_at_samples.count == 1 and r.violated_at_samples[0]
    assert np.isinf(r.margin_cont[1]).all()
    assert m.verdict.value != "HELD"
    assert m.certification["violation_free_episodes"] == 0


def test_summarize_reads_what_the_planner_keeps_between_samples():
    """``BatchResult.safety`` ("samples": the regions kept at the sample times only) breaks
    the premise continuous_time in every episode; "continuous" and a result that does not
    say break nothing."""
    import copy

    table = _table(0.05, delta=0.2)
    far = _recording(np.array([[[0.0, 6.0], [1.0, -6.0]]]), 15)
    r = run_episodes(CFG, ConstantVelocity(), table, far, X0, GOAL, mode="open")
    values = {}
    for safety in ("samples", "continuous"):
        q = copy.copy(r)
        q.safety = safety
        m = summarize(q, table)
        assert m.verdict.planner_safety == safety
        values[safety] = m.verdict
    assert values["samples"].premises["continuous_time"] == 15
    assert values["samples"].value == "CERTIFIED"
    assert values["continuous"].premises["continuous_time"] == 0
    assert values["continuous"].value == "HELD", values["continuous"].reasons


def test_judged_at_shifts_both_margins_and_round_trips(tmp_path):
    from cpjax.episodes import BatchResult

    far = _recording(np.array([[[0.0, 6.0]]]), 2)
    r = run_episodes(CFG, ConstantVelocity(), _table(0.05), far, X0, GOAL, mode="closed")
    j = r.judged_at(0.2)
    np.testing.assert_allclose(j.margin, r.margin + CFG.eps - 0.2)
    np.testing.assert_allclose(j.margin_cont, r.margin_cont + CFG.eps - 0.2)
    assert (j.eps, j.planner_eps) == (0.2, CFG.eps)
    back = j.judged_at(CFG.eps)
    np.testing.assert_allclose(back.margin_cont, r.margin_cont)
    assert back.planner_eps is None
    assert summarize(j, _table(0.05)).verdict.premises["planner_eps_matches"] == 2
    j.save_npz(tmp_path / "r.npz")
    loaded = BatchResult.load_npz(tmp_path / "r.npz")
    np.testing.assert_array_equal(loaded.margin_cont, j.margin_cont)
    assert (loaded.eps, loaded.planner_eps, loaded.H, loaded.L) == (0.2, CFG.eps, T, 1.0)


def test_event_levels_follow_the_theorems():
    from cpjax.conformal import joint_table

    rng = np.random.default_rng(0)
    R = rng.random((400, T, T))
    full = table_from_scores(R, 0.1, T)
    row0 = np.zeros((T, T), bool)
    row0[0] = True
    col0 = np.zeros((T, T), bool)
    col0[:, 0] = True
    assert full.event_level(row0) == pytest.approx(1 - 0.1)  # T cells of δ/T
    assert full.event_level(col0) == pytest.approx(1 - 0.1)
    three = np.zeros((T, T), bool)
    three[0, :3] = True
    assert full.event_level(three) == pytest.approx(1 - 3 * 0.1 / T)  # H < T: τ ≤ 3
    assert full.cell_level() == pytest.approx(1 - 0.1 / T)
    assert full.min_over_t().event_level(col0) is None  # no theorem for min over t
    assert full.min_over_t().cell_level() is None
    ablation = dataclasses.replace(full, C=np.zeros_like(full.C), method="ablation-C0")
    assert ablation.event_level(row0) is None
    jt = joint_table(R[:200], R[200:], 0.1, cells="all").table
    assert jt.event_level(row0) == pytest.approx(0.9) and jt.cell_level() == pytest.approx(0.9)


def test_cost_splits_and_violations_by_slack_follow_their_episodes():
    """The cost means over all / goal-reaching / fallback-free episodes, and violations
    split by slack use, each computed from the episodes they name."""
    far = _recording(np.array([[[0.0, 6.0]]]), 3)
    r = run_episodes(CFG, ConstantVelocity(), _table(0.05), far, X0, GOAL, mode="closed")
    fallback = np.zeros_like(r.fallback)
    fallback[0, 2] = True
    slack = np.zeros_like(r.slack)
    slack[1, 3] = slack[2, 0] = 0.2
    margin = np.full_like(r.margin_cont, 0.3)
    margin[2, 4] = -0.1
    r = dataclasses.replace(
        r,
        cost=np.array([1.0, 2.0, 6.0]),
        goal_reached=np.array([True, True, False]),
        fallback=fallback,
        slack=slack,
        margin_cont=margin,
    )
    m = summarize(r, _table(0.05))
    assert m.cost.all.mean == pytest.approx(3.0)
    assert m.cost.goal_reached.mean == pytest.approx(1.5)
    assert m.cost.no_fallback.mean == pytest.approx(4.0)
    assert m.cost.no_fallback.n == 2 and m.cost.headline == "all"
    s = m.violations_by_slack
    assert s.with_slack.to_json() == {"violations": 1, "episodes": 2}
    assert s.without_slack.to_json() == {"violations": 0, "episodes": 1}
    assert m.episodes_with_fallback.count == 1 and m.episodes_with_slack.count == 2
