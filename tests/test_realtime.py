"""The fast planner of issue #16: real-time iterations, the shared cold start, the
adaptive goal penalty and the second-order corrections, each against a naive or a
converged counterpart."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.conformal import table_from_scores
from cpjax.data import Trajectories
from cpjax.episodes import closed_loop, run_episodes
from cpjax.planning import MPCConfig
from cpjax.planning.dynamics import Bicycle
from cpjax.planning.sqp import MPCProblem, SeedCache, seed_first_solves, solve_mpc
from cpjax.planning.sqp.core import initial_inputs, terminal_sensitivity
from cpjax.predictors import ConstantVelocity
from cpjax.types import USABLE, Status

T = 10
BASE = dict(dt=0.25, slack=True, rho=1e4, eps=0.3, max_iter=40, max_iter_warm=8)
CONVERGED = MPCConfig(**BASE, slack_rescue=True)  # like for like: both rescue slack plans
FAST = MPCConfig.realtime(**BASE)
X0 = np.array([-3.0, 0.0, 0.0, 0.0])
GOAL = np.array([3.0, 0.0])


def _episodes(B=4, seed=0):
    """B recordings of 2 agents crossing the robot's path, swaying (t0 = 2)."""
    rng = np.random.default_rng(seed)
    S = 2 + T + 1
    pos = np.zeros((B, S, 2, 2), np.float32)
    for b in range(B):
        for j in range(2):
            # at the path's middle when the robot passes it (t ≈ 1.25 s)
            v = np.array([rng.uniform(-0.2, 0.2), rng.uniform(0.5, 1.0) * (-1 if j else 1)])
            p0 = np.array([rng.uniform(-0.8, 0.8), 0.0]) - (1.25 + 0.4 * j) * v
            t = (np.arange(S)[:, None] - 2) * BASE["dt"]
            # a sideways sway: the constant-velocity predictions change every step
            pos[b, :, j] = p0 + t * v + 0.3 * np.sin(2.5 * t) * np.array([1.0, 0.0])
    return Trajectories(pos, dt=BASE["dt"], t0=2)


def _table(C=0.3):
    return table_from_scores(np.full((50, T, T), C), 0.5, T)


def test_terminal_sensitivity_matches_finite_differences():
    cfg = MPCConfig(dt=0.25)
    bike = Bicycle(cfg.dt, cfg.length)
    jax.config.update("jax_enable_x64", True)
    try:
        x0 = np.array([-3.0, 0.2, 0.1, 1.5])
        us = np.random.default_rng(1).uniform(-0.3, 0.3, (6, 2))
        xs = np.asarray(bike.rollout(jnp.asarray(x0), jnp.asarray(us)))
        A, B, _ = (np.asarray(a) for a in bike.linearize(jnp.asarray(xs[:-1]), jnp.asarray(us)))
        G = terminal_sensitivity(A, B)
        h = 1e-6
        for k in range(6):
            for e in range(2):
                up, dn = us.copy(), us.copy()
                up[k, e] += h
                dn[k, e] -= h
                pu = np.asarray(bike.rollout(jnp.asarray(x0), jnp.asarray(up)))[-1, :2]
                pd = np.asarray(bike.rollout(jnp.asarray(x0), jnp.asarray(dn)))[-1, :2]
                np.testing.assert_allclose(G[:, k, e], (pu - pd) / (2 * h), atol=1e-6)
    finally:
        jax.config.update("jax_enable_x64", False)


def test_realtime_closed_loop_takes_fewer_qps_at_no_higher_cost():
    ep, table = _episodes(), _table()
    slow = run_episodes(CONVERGED, ConstantVelocity(), table, ep, X0, GOAL, mode="closed")
    fast = run_episodes(FAST, ConstantVelocity(), table, ep, X0, GOAL, mode="closed")
    assert (fast.status == Status.RTI.value).any()  # the acceptance test passes
    assert fast.goal_reached.all()
    # fewer SQP iterations in all, and fewer in the first step (the shared seed)
    assert fast.iterations.sum() < 0.6 * slow.iterations.sum()
    assert fast.iterations[:, 0].mean() < slow.iterations[:, 0].mean()
    # no dearer on average (the episodes may settle in other local optima: per-episode
    # agreement on 2000 ORCA episodes is measured by experiments/bench_episodes.py)
    assert fast.cost.mean() <= 1.02 * slow.cost.mean()


def test_realtime_batch_equals_the_serial_loop():
    ep, table = _episodes(3, seed=2), _table()
    r = run_episodes(FAST, ConstantVelocity(), table, ep, X0, GOAL, mode="closed")
    for b in range(3):
        one = closed_loop(FAST, ConstantVelocity(), table, ep.pos[b], ep.valid[b], 2, X0, GOAL)
        np.testing.assert_allclose(one.x, r.x[b], atol=1e-5)
        assert list(one.status) == list(r.status[b])


def test_open_loop_is_solved_to_convergence_even_with_rti_on():
    ep, table = _episodes(2, seed=3), _table()
    o = run_episodes(FAST, ConstantVelocity(), table, ep, X0, GOAL, mode="open")
    assert Status.RTI.value not in set(o.status.ravel())
    assert set(o.status.ravel()) <= {s.value for s in USABLE}


def test_seed_library_is_solved_once_and_seeds_every_first_solve():
    seeds = SeedCache()
    Y = np.tile(np.array([[[0.0, 0.2]]]), (T, 1, 1))
    p = MPCProblem(X0, Y, np.ones((T, 1), bool), np.full(T, 0.5), GOAL)
    out = seed_first_solves(FAST, [p, p], "piqp", seeds=seeds)
    n = seeds.solves
    assert n >= 3  # agent-free and at least one detour pair
    seed_first_solves(FAST, [p], "piqp", seeds=seeds)
    assert seeds.solves == n  # cached
    for q in out:
        assert q.first and q.u_init is not None and q.warm is not None
    # the chosen seed does not cut through the agent's region: a detour, not the straight
    # agent-free line through (0, 0.2)
    xs = np.asarray(
        Bicycle(FAST.dt, FAST.length).rollout(jnp.asarray(X0), jnp.asarray(out[0].u_init))
    )
    assert np.abs(xs[:, 1]).max() > 0.5
    # a seeded first solve reaches the plan of a cold one in fewer iterations
    cold = solve_mpc(CONVERGED, X0, Y, p.present, p.C, GOAL)
    s = solve_mpc(
        dataclasses.replace(CONVERGED, adaptive_penalty=True, soc_steps=3),
        X0,
        Y,
        p.present,
        p.C,
        GOAL,
        u_init=out[0].u_init,
        warm=out[0].warm,
        first=True,
    )
    assert s.status in USABLE and s.iterations < cold.iterations
    assert s.cost == pytest.approx(cold.cost, rel=0.02)


def test_adaptive_penalty_and_corrections_reach_the_same_plan_as_the_plain_sqp():
    Y = np.tile(np.array([[[0.0, 0.1]]]), (20, 1, 1))
    args = (
        np.array([-5.0, 0.0, 0.0, 0.0]),
        Y,
        np.ones((20, 1), bool),
        np.full(20, 0.5),
        np.array([5.0, 0.0]),
    )
    plain = solve_mpc(MPCConfig(eps=0.2), *args)
    tuned = solve_mpc(MPCConfig(eps=0.2, adaptive_penalty=True, soc_steps=3), *args)
    assert plain.status is Status.SOLVED and tuned.status is Status.SOLVED
    assert tuned.cost == pytest.approx(plain.cost, rel=1e-3)
    assert tuned.iterations <= plain.iterations


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(rti_ratio=0.05), "rti_ratio"),
        (dict(rti_ratio=1.5), "rti_ratio"),
        (dict(soc_steps=-1), "soc_steps"),
        (dict(cold_funnel=-0.1), "cold_funnel"),
    ],
)
def test_bad_realtime_settings_are_named(kw, match):
    with pytest.raises(ValueError, match=match):
        MPCConfig(**kw)


def test_initial_inputs_unchanged_for_unseeded_problems():
    p = MPCProblem(
        X0,
        np.zeros((T, 1, 2)),
        np.zeros((T, 1), bool),
        np.zeros(T),
        GOAL,
        u_init=initial_inputs(CONVERGED, X0, GOAL, T),
    )
    assert seed_first_solves(FAST, [p], "piqp", seeds=SeedCache())[0] is p


def test_condensed_backend_gives_the_sparse_backends_episodes():
    """The closed loop on the condensed QPs (DAQP, sparse fallback) against PIQP's
    sparse QPs: the same QPs to solver tolerance, so the same plans, statuses and
    costs (issue #26)."""
    eps = _episodes(B=6, seed=3)
    pred = ConstantVelocity()
    runs = {
        s: run_episodes(FAST, pred, _table(), eps, X0, GOAL, mode="closed", solver=s)
        for s in ("piqp", "condensed")
    }
    a, b = runs["piqp"], runs["condensed"]
    np.testing.assert_allclose(b.x, a.x, atol=2e-3)
    assert (np.isin(a.status, list(USABLE)) == np.isin(b.status, list(USABLE))).all()
    np.testing.assert_allclose(b.cost, a.cost, rtol=1e-3)
    assert np.array_equal(a.violated, b.violated)


def test_vectorised_seed_choice_equals_the_per_problem_minimum():
    """seed_first_solves scores every library plan for every problem at once; each
    problem must get the plan of least merit, as a loop over plans finds it."""
    from cpjax.planning.feasibility import violations
    from cpjax.planning.sqp.drivers import SEED_CLEARANCE, SEED_CLEARANCE_PRICE

    def naive_merit(cfg, sol, p):  # the merit written out for one plan and one problem
        Y = np.where(p.present[..., None], p.Y, 0.0)
        r = cfg.eps + cfg.L * p.C
        short, _ = violations(cfg, sol.x, Y, p.present, r, p.goal, False, p.Y0)
        room, _ = violations(cfg, sol.x, Y, p.present, r + SEED_CLEARANCE, p.goal, False, p.Y0)
        return sol.cost + cfg.rho * short.sum() + SEED_CLEARANCE_PRICE * room.sum()

    cfg = FAST
    rng = np.random.default_rng(5)
    problems = []
    for _ in range(6):
        Y = rng.uniform(-1.0, 1.0, (T, 2, 2)) + rng.uniform(-0.5, 0.5, 2)
        present = rng.random((T, 2)) < 0.8
        Y0 = Y[0] + rng.normal(0, 0.05, (2, 2))
        problems.append(MPCProblem(X0, Y, present, np.full(T, 0.3), GOAL, Y0=Y0))
    seeds = SeedCache()
    out = seed_first_solves(cfg, problems, "piqp", seeds=seeds)
    library = seeds.get(cfg, problems[0], "piqp")
    assert len(library) >= 3
    picks = set()
    for p, o in zip(problems, out, strict=True):
        merits = [naive_merit(cfg, s, p) for s in library]
        k = int(np.argmin(merits))
        np.testing.assert_array_equal(o.u_init, library[k].u)
        picks.add(k)
    assert len(picks) >= 2  # the choice depends on the problem: the test can tell them apart


@pytest.mark.parametrize("solver", ["piqp", "condensed"])
def test_seed_libraries_of_many_starts_are_solved_in_one_batch(solver):
    """Episodes with their own starts and goals (the crowds' at-scale runs) get their
    libraries from one batched solve: the same plans as each library solved alone
    (to the solvers' tolerance), one library per distinct (start, goal), none solved
    twice."""
    cfg = FAST
    rng = np.random.default_rng(3)
    Y = rng.uniform(-1.0, 1.0, (T, 2, 2))
    present = np.ones((T, 2), bool)
    starts = [X0, X0 + np.array([0.0, 0.5, 0.0, 0.0]), X0 + np.array([0.3, -0.4, 0.1, 0.0])]
    problems = [MPCProblem(x, Y, present, np.full(T, 0.3), GOAL) for x in starts]
    problems.append(problems[1])  # a repeated start: the same library, solved once
    seeds = SeedCache()
    many = seeds.get_many(cfg, problems, solver)
    per_library = len(many[0])
    assert per_library >= 3
    assert seeds.solves == 3 * (1 + 4)  # three distinct starts, five plans each
    assert many[3] is many[1]
    for p, lib in zip(problems[:3], many[:3], strict=True):
        alone = SeedCache().get(cfg, p, solver)
        assert len(alone) == len(lib)
        for a, b in zip(alone, lib, strict=True):
            # the batch differs from a lone solve in float rounding only (the QP solvers'
            # tolerances, 1e-6 relative): accelerations of up to 8 m/s² agree to 1e-4
            np.testing.assert_allclose(a.u, b.u, rtol=1e-4, atol=1e-4)
            assert abs(a.cost - b.cost) <= 1e-5 * max(1.0, abs(a.cost))
    assert seeds.get_many(cfg, problems, solver)[0] is many[0]  # kept: nothing solved again
    assert seeds.solves == 15
