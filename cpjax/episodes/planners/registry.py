"""Planners by name: the built-in ones, a user's ``module:object``, and the MPCConfig of
older callers (cpjax's SQP of that config)."""

from __future__ import annotations

import importlib
import os
import sys
from typing import Any

from cpjax.episodes.planners.base import FunctionPlanner, Planner, is_planner
from cpjax.planning.backends import OSQPSettings
from cpjax.planning.config import MPCConfig
from cpjax.types import PLANNERS

#: the built-in planners, by the name the command line and ``[planner]`` tables use
BUILTIN = PLANNERS


def as_planner(
    obj: Any, *, solver: str = "osqp", osqp: OSQPSettings | None = None, workers: int = 1
) -> Planner:
    """``obj`` as a planner: a planner as it is, an :class:`MPCConfig` as cpjax's SQP of
    it (with the QP ``solver``, ``osqp`` settings and ``workers`` threads), a plain
    function ``fn(step) -> u`` as a :class:`FunctionPlanner` (of the default robot)."""
    if isinstance(obj, MPCConfig):
        from cpjax.episodes.planners.sqp import SQPPlanner

        return SQPPlanner(obj, solver=solver, osqp=osqp, workers=workers)
    if is_planner(obj):
        for attr in ("cfg", "name"):
            if not hasattr(obj, attr):
                raise TypeError(
                    f"the planner {obj!r} has no {attr!r}: a planner names its robot "
                    "(cfg: an MPCConfig) and itself (name)."
                )
        if not isinstance(obj.cfg, MPCConfig):
            raise TypeError(f"planner {obj.name!r}: cfg must be an MPCConfig; got {obj.cfg!r}.")
        return obj
    if callable(obj) and not isinstance(obj, type):
        return FunctionPlanner(obj, name=getattr(obj, "__name__", "function"))
    raise TypeError(f"expected a planner (init and plan), an MPCConfig or a function; got {obj!r}.")


def make_planner(name: str, cfg: MPCConfig, **options: Any) -> Planner:
    """A planner of the robot ``cfg``: one of :data:`BUILTIN` (``options`` its
    keywords), or ``module:object`` where the object is a planner, a class taking
    ``cfg`` (and the options), or a function of the step (a :class:`FunctionPlanner`)."""
    if name == "sqp":
        from cpjax.episodes.planners.sqp import SQPPlanner

        return SQPPlanner(cfg, **options)
    if name == "ipopt":
        from cpjax.episodes.planners.ipopt import IpoptPlanner

        return IpoptPlanner(cfg, **options)
    if name == "sampling":
        from cpjax.episodes.planners.sampling import SamplingPlanner

        return SamplingPlanner(cfg, **options)
    if name == "cbf":
        from cpjax.episodes.planners.cbf import CBFPlanner

        return CBFPlanner(cfg, **options)
    if ":" not in name:
        raise ValueError(
            f"unknown planner {name!r}: use one of {', '.join(BUILTIN)} or module:object "
            "(an importable planner, planner class or function)."
        )
    obj = load_object(name)
    if isinstance(obj, type):
        obj = obj(cfg, **options)
    elif options:
        raise ValueError(f"planner {name!r} is an instance; options {sorted(options)} don't apply.")
    if not is_planner(obj) and callable(obj):
        return FunctionPlanner(obj, cfg, name=name)
    return as_planner(obj)


def load_object(spec: str) -> Any:
    """The object ``module:attr`` (attr may be dotted) names, with errors that say which
    part is missing. A module not on sys.path is looked for in the working directory."""
    mod_name, _, attr = spec.partition(":")
    if not mod_name or not attr:
        raise ValueError(f"planner {spec!r} must be module:object.")
    try:
        obj = importlib.import_module(mod_name)
    except ModuleNotFoundError as e:
        # the command line's sys.path lacks the working directory (uvicorn's rule: look
        # there too), so ``cpjax ... --planner my_module:Obj`` finds ./my_module.py
        cwd = os.getcwd()
        if e.name != mod_name.split(".")[0] or cwd in sys.path:
            raise ValueError(f"planner {spec!r}: cannot import module {mod_name!r} ({e}).") from e
        sys.path.insert(0, cwd)
        try:
            obj = importlib.import_module(mod_name)
        except ImportError as e2:
            sys.path.remove(cwd)
            raise ValueError(
                f"planner {spec!r}: cannot import module {mod_name!r} ({e2}; looked in the "
                "working directory too)."
            ) from e2
    except ImportError as e:
        raise ValueError(f"planner {spec!r}: cannot import module {mod_name!r} ({e}).") from e
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"planner {spec!r}: {mod_name!r} has no {attr!r}.")
        obj = getattr(obj, part)
    return obj
