"""The same MPC as a nonlinear program in CasADi, solved with Ipopt (the paper's solver).

For the reference check and the benchmark only: CasADi is an optional dependency
(``pip install -e ".[bench]"``), imported when this module is used. The NLP matches
:mod:`cpjax.planning.qp`: the bicycle as equality constraints, the smooth region
constraints ‖p_k − Ŷ_{k,j}‖² ≥ (ε + L·C_k)², the same inscribed goal polygon (or goal
cost), the same bounds and cost. It has no trust region or proximal term.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from cpjax.planning import objective
from cpjax.planning.config import MPCConfig
from cpjax.planning.qp.assemble import goal_polygon


@dataclasses.dataclass
class IpoptResult:
    success: bool
    status: str
    u: np.ndarray
    x: np.ndarray
    cost: float
    iterations: int
    time_s: float


class IpoptMPC:
    """A CasADi Opti problem for one shape (M steps, n_r region steps, N agents), built
    once; :meth:`solve` sets the parameters and the initial guess."""

    def __init__(self, cfg: MPCConfig, M: int, n_r: int, N: int):
        import casadi as ca

        self.cfg, self.M, self.n_r, self.N = cfg, M, n_r, N
        opti = ca.Opti()
        X = opti.variable(4, M + 1)
        U = opti.variable(2, M)
        x0 = opti.parameter(4)
        Y = opti.parameter(2 * N, n_r)
        R = opti.parameter(n_r)
        act = opti.parameter(N, n_r)
        g = opti.parameter(2)
        opti.subject_to(X[:, 0] == x0)
        d, ell = cfg.dt, cfg.length
        for k in range(M):
            px, py, th, v = X[0, k], X[1, k], X[2, k], X[3, k]
            phi, a = U[0, k], U[1, k]
            nxt = ca.vertcat(
                px + d * v * ca.cos(th),
                py + d * v * ca.sin(th),
                th + d * v / ell * ca.tan(phi),
                v + d * a,
            )
            opti.subject_to(X[:, k + 1] == nxt)
        opti.subject_to(opti.bounded(-cfg.phi_max, U[0, :], cfg.phi_max))
        opti.subject_to(opti.bounded(-cfg.a_max, U[1, :], cfg.a_max))
        opti.subject_to(opti.bounded(cfg.v_min, X[3, 1:], cfg.v_max))
        opti.subject_to(opti.bounded(cfg.box[0], X[0, 1:], cfg.box[1]))
        opti.subject_to(opti.bounded(cfg.box[2], X[1, 1:], cfg.box[3]))
        for k in range(n_r):
            for j in range(N):
                dx = X[0, k + 1] - Y[2 * j, k]
                dy = X[1, k + 1] - Y[2 * j + 1, k]
                # inactive agents get act = 0: the constraint reads 0 >= 0
                opti.subject_to(act[j, k] * (dx**2 + dy**2 - R[k] ** 2) >= 0)
        # the planner's J, the same expression the SQP evaluates (objective.mpc_cost)
        J = objective.mpc_cost(cfg, X[3, 1:], U, X[0:2, M], g, sumsq=ca.sumsqr)
        if cfg.goal_mode == "terminal":
            normals, apothem = goal_polygon(cfg.goal_sides)
            for nrm in normals:
                opti.subject_to(
                    nrm[0] * (X[0, M] - g[0]) + nrm[1] * (X[1, M] - g[1]) <= cfg.r_goal * apothem
                )
        opti.minimize(J)
        opti.solver(
            "ipopt",
            {
                "print_time": False,
                "ipopt.print_level": 0,
                "ipopt.sb": "yes",
                "ipopt.max_iter": 500,
                "ipopt.tol": 1e-8,
            },
        )
        self.ca, self.opti = ca, opti
        self.X, self.U, self.x0, self.Y, self.R, self.act, self.g = X, U, x0, Y, R, act, g
        self._last = None

    def solve(self, x0, Y, present, C, goal, u_init, x_init, lam_init=None) -> IpoptResult:
        """Y f[n_r, N, 2], present bool[n_r, N], C f[n_r], initial guesses u f[M, 2] and
        x f[M+1, 4]; ``lam_init`` warm-starts the multipliers (a previous result's)."""
        o = self.opti
        o.set_value(self.x0, x0)
        o.set_value(self.Y, np.asarray(Y).transpose(1, 2, 0).reshape(2 * self.N, self.n_r))
        o.set_value(self.R, self.cfg.eps + self.cfg.L * np.asarray(C))
        o.set_value(self.act, np.asarray(present, float).T)
        o.set_value(self.g, goal)
        o.set_initial(self.U, np.asarray(u_init).T)
        o.set_initial(self.X, np.asarray(x_init).T)
        if lam_init is not None:
            o.set_initial(o.lam_g, lam_init)
        start = time.perf_counter()
        try:
            sol = o.solve()
            ok, st = True, sol.stats()
            u, x, J = sol.value(self.U).T, sol.value(self.X).T, float(sol.value(o.f))
            self._last = sol.value(o.lam_g)
        except RuntimeError:
            st = o.stats()
            ok = False
            u, x, J = o.debug.value(self.U).T, o.debug.value(self.X).T, float("nan")
        return IpoptResult(
            ok,
            str(st.get("return_status")),
            np.atleast_2d(u),
            np.atleast_2d(x),
            J,
            int(st.get("iter_count", -1)),
            time.perf_counter() - start,
        )

    @property
    def last_multipliers(self):
        return self._last
