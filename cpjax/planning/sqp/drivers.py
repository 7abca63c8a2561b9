"""Drivers of the SQP generator: one problem (:func:`solve_mpc`) or many in lock-step
(:func:`solve_mpc_batch`), with the same iterates."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from cpjax.planning import objective
from cpjax.planning.backends import SHARED, OSQPBackend, make_backend
from cpjax.planning.config import MPCConfig
from cpjax.planning.feasibility import violations
from cpjax.planning.qp.assemble import assemble_batch
from cpjax.planning.sqp.batch import sqp_batch
from cpjax.planning.sqp.core import initial_inputs, sqp_with_restarts
from cpjax.planning.sqp.model import MODELS, ModelCache, linearise_stages, rollouts
from cpjax.planning.sqp.requests import (
    Evaluate,
    Linearise,
    MPCProblem,
    QPWarmStart,
    Rollout,
    Solution,
    SolveQP,
    SolveSQP,
)
from cpjax.planning.timing import STEP_TIMES, now
from cpjax.types import USABLE


def batched_rollouts(
    rollout: Callable[..., Any], reqs: Sequence[Rollout | Evaluate]
) -> list[np.ndarray]:
    """All rollout requests in one call (:func:`~cpjax.planning.sqp.model.rollouts`),
    their inputs zero-padded to a common length."""
    M = max(len(r.us) for r in reqs)
    us = np.zeros((len(reqs), M, 2))
    for i, r in enumerate(reqs):
        us[i, : len(r.us)] = r.us
    xs = rollouts(rollout, np.stack([r.x0 for r in reqs]), us)
    return [xs[i, : len(r.us) + 1] for i, r in enumerate(reqs)]


def batched_evaluations(rollout: Callable[..., Any], reqs: list[Evaluate]) -> list[tuple]:
    """All evaluation requests of a round: the rollouts in one call
    (:func:`batched_rollouts`), then the violations of every group of requests whose
    scenes share a key in one vectorised call (:func:`~cpjax.planning.feasibility.
    violations` over a leading batch axis)."""
    xs_all = batched_rollouts(rollout, reqs)
    groups: dict = {}
    for i, r in enumerate(reqs):
        groups.setdefault((r.scene.key, len(r.us)), []).append(i)
    out: list = [None] * len(reqs)
    for idx in groups.values():
        sc = [reqs[i].scene for i in idx]
        xs = np.stack([xs_all[i] for i in idx])
        Y0 = None if sc[0].Y0 is None else np.stack([s.Y0 for s in sc])
        reg, gv = violations(
            sc[0].cfg,
            xs,
            np.stack([s.Y for s in sc]),
            np.stack([s.present for s in sc]),
            np.stack([s.radius for s in sc]),
            np.stack([s.goal for s in sc]),
            sc[0].goal_rows,
            Y0,
        )
        for k, i in enumerate(idx):
            out[i] = (xs_all[i], reg[k], float(np.asarray(gv)[k]))
    return out


def batched_models(model: Callable[..., Any], reqs: list[Linearise]) -> list[list[np.ndarray]]:
    """All linearisation requests in one call: the stages of every problem stacked on
    one axis (the model is per stage)."""
    sizes = [len(r.us) for r in reqs]
    outs = linearise_stages(
        model, np.concatenate([r.xs for r in reqs]), np.concatenate([r.us for r in reqs])
    )
    cuts = np.cumsum([0] + sizes)
    return [[o[a:b] for o in outs] for a, b in zip(cuts[:-1], cuts[1:], strict=True)]


def _solve_qps(reqs: list[SolveQP], pool: ThreadPoolExecutor | None) -> list:
    """The QP requests of one round: assembled in bulk per (structure, config), then
    solved in one call per group where the group shares a backend with ``solve_batch``
    (the condensed backend), else one by one (or over the pool); answers in request
    order."""
    datas: list = [None] * len(reqs)
    groups: dict = {}
    for i, r in enumerate(reqs):
        groups.setdefault((r.structure, r.cfg), []).append(i)
    out: list = [None] * len(reqs)
    single = []
    for (st, qcfg), idx in groups.items():
        t = now()
        for i, d in zip(idx, assemble_batch(qcfg, st, [reqs[i].inputs for i in idx]), strict=True):
            datas[i] = d
        STEP_TIMES.add("assemble", now() - t)
        backend = reqs[idx[0]].backend
        if hasattr(backend, "solve_batch") and all(reqs[i].backend is backend for i in idx):
            results = backend.solve_batch(
                st, [datas[i] for i in idx], [reqs[i].warm_y for i in idx]
            )
            for i, res in zip(idx, results, strict=True):
                out[i] = (res, datas[i])
        else:
            single += idx
    jobs = [(reqs[i], datas[i]) for i in single]
    t = now()
    if pool is not None:
        answers = list(pool.map(lambda job: job[0].run(job[1]), jobs))
    else:
        answers = [r.run(d) for r, d in jobs]
    STEP_TIMES.add("qp_solver", now() - t)
    for i, a in zip(single, answers, strict=True):
        out[i] = a
    return out


def _solve_sqps(reqs: list[SolveSQP], models: ModelCache) -> list[Solution]:
    """A round's whole-SQP requests: one batched SQP per config."""
    out: list = [None] * len(reqs)
    groups: dict = {}
    for i, r in enumerate(reqs):
        groups.setdefault(r.cfg, []).append(i)
    for cfg, idx in groups.items():
        sols = sqp_batch(
            cfg,
            [reqs[i].problem for i in idx],
            [reqs[i].backend for i in idx],
            models,
            cold=[reqs[i].cold for i in idx],
            u_inits=[reqs[i].u_init for i in idx],
        )
        for i, s in zip(idx, sols, strict=True):
            out[i] = s
    return out


def solve_mpc_batch(
    cfg: MPCConfig,
    problems: list[MPCProblem],
    backends: list,
    pool: ThreadPoolExecutor | None = None,
    models: ModelCache = MODELS,
    batched: bool | None = None,
) -> list[Solution]:
    """Solve many MPC problems in lock-step; the same iterates as :func:`solve_mpc`.

    Each round gathers every unfinished problem's request and answers them by kind: one
    vmapped JAX call for all rollouts, one for all linearisations, and the QPs over
    ``pool`` (OSQP releases the GIL, so threads run them in parallel).

    Args:
      problems: the MPCProblems. backends: one QP backend per problem (a backend must
        not be shared between threads; each holds that problem's warm-started workspace).
      pool: optional thread pool for the QPs. models: the jitted model functions.
      batched: run each round's SQPs as one batched SQP on arrays
        (:func:`~cpjax.planning.sqp.batch.sqp_batch`, issue #26) rather than one
        generator per problem; None: batched where the backends solve a round's QPs in
        one call (``solve_batch``: the condensed backend).
    Returns:
      Solutions in problem order. ``time_s`` is the batch's wall time divided by the
      number of problems (the amortised time per solve); ``qp_time_s`` stays per problem.
    """
    if len(backends) != len(problems):
        raise ValueError(f"need one backend per problem; got {len(backends)} for {len(problems)}.")
    start = time.perf_counter()
    rollout, model = models.get(cfg)
    if batched is None:
        batched = all(hasattr(b, "solve_batch") for b in backends)
    gens = [sqp_with_restarts(cfg, p, b, batched) for p, b in zip(problems, backends, strict=True)]
    results: list[Solution | None] = [None] * len(gens)
    pending: dict[int, Any] = {}

    def advance(i, value, first=False):
        try:
            pending[i] = next(gens[i]) if first else gens[i].send(value)
        except StopIteration as stop:
            results[i] = stop.value
            pending.pop(i, None)

    for i in range(len(gens)):
        advance(i, None, first=True)
    while pending:
        groups: dict[type, list[int]] = {}
        for i, req in pending.items():
            groups.setdefault(type(req), []).append(i)
        answers: dict[int, Any] = {}
        outs: list[Any]
        for kind, idx in groups.items():
            t = now()
            if kind is Evaluate:
                outs = batched_evaluations(rollout, [pending[i] for i in idx])
                STEP_TIMES.add("judge", now() - t)
            elif kind is Rollout:
                outs = batched_rollouts(rollout, [pending[i] for i in idx])
                STEP_TIMES.add("judge", now() - t)
            elif kind is Linearise:
                outs = batched_models(model, [pending[i] for i in idx])
                STEP_TIMES.add("linearise", now() - t)
            elif kind is SolveQP:
                outs = _solve_qps([pending[i] for i in idx], pool)
            elif kind is SolveSQP:
                outs = _solve_sqps([pending[i] for i in idx], models)
            else:  # pragma: no cover - a new request kind without a driver
                raise TypeError(f"no driver for the SQP request {kind.__name__}")
            answers.update(zip(idx, outs, strict=True))
        for i, out in answers.items():
            advance(i, out)
    share = (time.perf_counter() - start) / max(1, len(gens))
    done = [s for s in results if s is not None]
    assert len(done) == len(gens), "every SQP returned a Solution"
    return [dataclasses.replace(s, time_s=share) for s in done]


#: radii (m) of the virtual disc at the midpoint of start and goal that the detour seeds
#: of :class:`SeedCache` pass on the left and on the right
DETOUR_RADII = (1.0, 2.0)


class SeedCache:
    """A small library of plans that seed first solves, per (planner, start, goal,
    shape, backend kind): the agent-free plan, and detours that pass a virtual disc at
    the midpoint of start and goal on either side (radii :data:`DETOUR_RADII`). Each is
    solved once; a serial loop over episodes reuses them. ``solves`` counts the library
    solves run."""

    def __init__(self, limit: int = 64):
        self.limit = limit
        self._items: dict = {}
        self.solves = 0

    def _key(self, cfg: MPCConfig, problem: MPCProblem, solver: str, osqp: Any) -> tuple:
        x0 = np.asarray(problem.x0, np.float64)
        goal = np.asarray(problem.goal, np.float64)
        shape = np.asarray(problem.Y).shape
        return (cfg, x0.tobytes(), goal.tobytes(), shape, problem.steps, solver, osqp)

    def get(
        self, cfg: MPCConfig, problem: MPCProblem, solver: str, osqp: Any = None
    ) -> tuple[Solution, ...]:
        """The usable library plans for ``problem``'s start, goal and shape (empty when
        none is usable)."""
        return self.get_many(cfg, [problem], solver, osqp)[0]

    def get_many(
        self, cfg: MPCConfig, problems: list[MPCProblem], solver: str, osqp: Any = None
    ) -> list[tuple[Solution, ...]]:
        """The libraries of ``problems`` (one per problem, in order). The libraries not
        kept yet are solved together, in one lock-step :func:`solve_mpc_batch` (a batch
        of episodes with their own starts and goals, the at-scale runs, pays one batched
        solve, not one per episode); each library plan on its own backend, or on one
        shared backend where the solver keeps no per-problem warm start (PIQP, the
        condensed backend), as the episode runner does."""
        keys = [self._key(cfg, p, solver, osqp) for p in problems]
        missing: dict[tuple, list[MPCProblem]] = {}
        for k, p in zip(keys, problems, strict=True):
            if k not in self._items and k not in missing:
                x0 = np.asarray(p.x0, np.float64)
                goal = np.asarray(p.goal, np.float64)
                missing[k] = _library_problems(cfg, x0, goal, np.asarray(p.Y).shape, p.steps)
        if missing:
            flat = [q for lib in missing.values() for q in lib]
            converged = dataclasses.replace(cfg, rti=False)  # library plans are converged
            if solver in SHARED:
                backends = [make_backend(solver, osqp, max_workspaces=4)] * len(flat)
            else:
                backends = [make_backend(solver, osqp) for _ in flat]
            sols = solve_mpc_batch(converged, flat, backends)
            self.solves += len(flat)
            at = 0
            for k, lib in missing.items():
                part = sols[at : at + len(lib)]
                at += len(lib)
                self._items[k] = tuple(s for s in part if s.status in USABLE and s.u is not None)
        out = [self._items[k] for k in keys]
        while len(self._items) > max(self.limit, len(set(keys))):
            del self._items[next(iter(self._items))]
        return out

    def clear(self) -> None:
        self._items.clear()


def _library_problems(cfg, x0, goal, shape, steps) -> list[MPCProblem]:
    """The agent-free problem and the detour problems of one start, goal and shape."""
    n_r, N, _ = shape
    free = MPCProblem(
        x0, np.zeros(shape), np.zeros((n_r, N), bool), np.zeros(n_r), goal, steps=steps
    )
    out = [free]
    if N == 0 or cfg.L <= 0:
        return out
    Y = np.zeros(shape)
    Y[:, 0] = 0.5 * (x0[:2] + goal)
    present = np.zeros((n_r, N), bool)
    present[:, 0] = True
    base = initial_inputs(cfg, x0, goal, steps or n_r)
    M = len(base)
    for r in DETOUR_RADII:
        if r <= cfg.eps:
            continue
        C = np.full(n_r, (r - cfg.eps) / cfg.L)
        for side in (1.0, -1.0):
            guess = base.copy()
            guess[: M // 2, 0] = side * 0.3
            guess[M // 2 :, 0] = -side * 0.3
            out.append(MPCProblem(x0, Y, present, C, goal, u_init=guess, steps=steps, first=True))
    return out


#: the seed choice's soft preference for room to spare: clearance (m) beyond the regions,
#: and its price per metre short of it (of two plans that both keep out, the one that
#: passes the agents farther is the better start; mirror-image detours tie otherwise)
SEED_CLEARANCE = 0.5
SEED_CLEARANCE_PRICE = 100.0


def _seed_merits(cfg: MPCConfig, library: tuple, problems: list) -> np.ndarray:
    """How good a start each library plan is for each problem, f64[P, L]: the planner's J,
    the region violation priced as in the SQP, and the clearance shortfall priced softly,
    in one vectorised :func:`~cpjax.planning.feasibility.violations` call per price."""
    P, L = len(problems), len(library)
    N = max(np.shape(p.present)[-1] for p in problems)  # screened problems differ in N

    def padded(a, axis, fill):  # one problem's agent axis padded to N columns
        a = np.asarray(a)
        pad = [(0, 0)] * a.ndim
        pad[axis] = (0, N - a.shape[axis])
        return np.pad(a, pad, constant_values=fill)

    present = np.stack([padded(np.asarray(p.present, bool), 1, False) for p in problems])
    Y = np.stack([padded(np.asarray(p.Y, np.float64), 1, 0.0) for p in problems])
    Y = np.where(present[..., None], Y, 0.0)
    radius = cfg.eps + cfg.L * np.stack([np.asarray(p.C, np.float64) for p in problems])
    Y0 = np.stack(
        [
            np.full((N, 2), np.nan)
            if p.Y0 is None
            else padded(np.asarray(p.Y0, np.float64), 0, np.nan)
            for p in problems
        ]
    )
    xs = np.stack([np.asarray(s.x, np.float64) for s in library])

    def each(a, lead):  # problems on axis 0, plans on axis 1
        return np.broadcast_to(a, (P, L) + a.shape[len(lead) :])

    args = dict(
        Y=each(Y[:, None], (P, 1)),
        present=each(present[:, None], (P, 1)),
        goal=np.zeros((P, L, 2)),
        goal_rows=False,
        Y0=each(Y0[:, None], (P, 1)),
    )
    X = each(xs[None], (1, L))
    r = each(radius[:, None], (P, 1))
    short, _ = violations(cfg, X, radius=r, **args)
    room, _ = violations(cfg, X, radius=r + SEED_CLEARANCE, **args)
    mu = cfg.rho if cfg.slack else cfg.mu_hard
    cost = np.array([s.cost for s in library])[None, :]
    short = objective.weighted_misses(cfg, short, 0.0)
    return cost + mu * short.sum(axis=(2, 3)) + SEED_CLEARANCE_PRICE * room.sum(axis=(2, 3))


#: the seeds the episode runner uses unless given another cache
SEEDS = SeedCache()


def seed_first_solves(
    cfg: MPCConfig,
    problems: list[MPCProblem],
    solver: str,
    osqp: Any = None,
    seeds: SeedCache = SEEDS,
) -> list[MPCProblem]:
    """First solves (no ``u_init``) started from the best plan of a shared library
    instead of :func:`~cpjax.planning.sqp.core.initial_inputs`.

    The episodes of a study share x0 and the goal, so the ≈ 50-iteration cold solve from
    rest is paid once per library plan (:class:`SeedCache`: agent-free, and detours
    left and right of a virtual disc), and every episode's first solve starts from the
    library plan with the lowest J + priced region violation on its own predictions,
    with that plan's QP primal-dual solution (``first=True``: the cold iteration cap
    and the cold restarts still apply). Problems that already have a ``u_init`` are
    returned unchanged.
    """
    out = list(problems)
    groups: dict = {}
    cold = [i for i, p in enumerate(problems) if p.u_init is None]
    libraries = seeds.get_many(cfg, [problems[i] for i in cold], solver, osqp) if cold else []
    for i, library in zip(cold, libraries, strict=True):
        if library:
            groups.setdefault(id(library), (library, []))[1].append(i)
    for library, idx in groups.values():
        shapes = {np.shape(problems[i].Y) for i in idx}
        if len(shapes) > 1:  # (one library serves one shape)
            raise AssertionError("a seed library shared by problems of different shapes")
        best = np.argmin(_seed_merits(cfg, library, [problems[i] for i in idx]), axis=1)
        for i, k in zip(idx, best, strict=True):
            seed = library[k]
            out[i] = dataclasses.replace(problems[i], u_init=seed.u, warm=seed.qp, first=True)
    return out


def solve_mpc(
    cfg: MPCConfig,
    x0: np.ndarray,
    Y: np.ndarray,
    present: np.ndarray,
    C: np.ndarray,
    goal: np.ndarray,
    u_init: np.ndarray | None = None,
    backend: Any = None,
    warm: QPWarmStart | None = None,
    steps: int | None = None,
    first: bool = False,
    Y0: np.ndarray | None = None,
) -> Solution:
    """Solve the MPC at one step (the fields of :class:`MPCProblem`).

    Args:
      x0: f64[4] current state. Y: f64[n_r, N, 2] predictions Ŷ_{t+k|t}, k = 1..n_r
        (n_r = min(H, M)); present: bool[n_r, N] agents to avoid (others may be NaN).
      C: f64[n_r] region radii C_{t+k|t} (+∞ allowed: reported INFEASIBLE).
      goal: f64[2]. u_init: f64[M, 2] initial inputs (warm start); M is its length, or
        ``steps`` (default n_r) when None, when ``initial_inputs`` gives the guess.
      backend: a QP backend (kept across calls to reuse workspaces; default OSQP).
      warm: ``Solution.qp`` of an earlier solve, with ``u_init``: its QP solution
        (shifted one stage when that solve had one more step) warm-starts the QP solver
        and gives the first QP its curvature and trust radius.
      first: ``u_init`` seeds a first solve (see :class:`MPCProblem`).
      Y0: f64[N, 2] the agents' observed positions now (see :class:`MPCProblem`).
    """
    backend = backend or OSQPBackend()
    problem = MPCProblem(x0, Y, present, C, goal, u_init, warm, steps, first, Y0)
    return solve_mpc_batch(cfg, [problem], [backend])[0]
