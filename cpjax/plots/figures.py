"""Figures of the studies (matplotlib, Agg): score histograms with C lines (the paper's
Fig. 2), snapshots of an episode (Fig. 3 / Fig. 5), a GIF of one episode, and one
episode at its closest approach (the report's worst episodes).

Every snapshot explains itself: axes in metres, a legend (the robot, its plan, the agents,
the predictions, the regions, the goal), the time step, the controller's verdict and the
episode's closest approach; scenario 2's intersection (road, sidewalks, crosswalks) is
drawn under the scene.

What is drawn where the data hold less than the picture wants: the open loop applies its
one plan whole, so its plan is the robot's path from t on; the closed loop's plans at each
step are not recorded in a :class:`~cpjax.episodes.runner.BatchResult`, so its panels draw
the path it then drove, labelled so.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cpjax.io import atomic_path, save_figure
from cpjax.types import Mode

if TYPE_CHECKING:
    from cpjax.conformal.table import RegionTable
    from cpjax.data.trajectories import Trajectories
    from cpjax.episodes.result import BatchResult, Predictions
    from cpjax.sim.intersection import IntersectionConfig

ROBOT, PLAN, AGENT, PRED, REGION, GOAL, CLOSEST = (
    "tab:blue",
    "tab:cyan",
    "black",
    "tab:red",
    "tab:green",
    "navy",
    "magenta",
)
# scenario 2's intersection: road, sidewalks, crosswalks (face, edge)
SURFACES = {"road": ("#d9d9d9", "none"), "sidewalk": ("#eadfc4", "#c9b88f")}
CROSSWALK = ("white", "#9a9a9a")
# the intersection simulator's name for its recordings (cpjax.studies.scenario2)
INTERSECTION_SOURCE = "intersection simulator"
DENSE = 201  # points per interval where the closest approach is located


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def score_histograms(
    scores: np.ndarray,
    C_by_T: dict,
    path: Path,
    t: int = 10,
    taus: tuple[int, ...] = (15, 18),
    dt: float = 0.125,
) -> None:
    """Histograms of R_{τ|t} over the calibration set for τ ∈ taus at step t, with the
    region C_{τ|t} for several mission lengths T (δ̄ = δ/T): scores f[K, T, H]."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(taus), figsize=(5 * len(taus), 3.4))
    for ax, tau in zip(np.atleast_1d(axes), taus, strict=True):
        k = tau - t
        R = scores[:, t, k - 1]
        ax.hist(R, bins=60, color="0.6", label="calibration scores")
        for i, (T_, C) in enumerate(C_by_T.items()):
            ax.axvline(C[t][k - 1], color=f"C{i}", lw=1.5, label=f"C (T = {T_})")
        ax.set_title(f"R_{{τ|t}}, τ = {tau}, t = {t} ({k * dt:.3g} s ahead)")
        ax.set_xlabel("nonconformity score (m)")
        ax.legend(fontsize=8)
    axes = np.atleast_1d(axes)
    axes[0].set_ylabel("calibration recordings")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------ the scene of an episode


@dataclasses.dataclass(frozen=True)
class Scene:
    """What an episode is drawn in.

    Attributes:
      test: the test Trajectories (pos f32[B, S, N, 2], valid bool[B, S, N], t0, dt).
      preds: the episodes' Predictions (pred f32[T, H, N, 2, B]).
      table: the RegionTable the controller planned with (C[t, κ−1] = C_{t+κ|t}).
      goal: the goal (x, y) in m; r_goal: its radius in m.
      box: the axes' limits (x_min, x_max, y_min, y_max) in m.
      road: an IntersectionConfig drawn under the scene, None for none, or "auto": the
        intersection's default geometry when ``test`` comes from its simulator (the
        scenario-2 study's data), else none.
    """

    test: Any
    preds: Any
    table: Any
    goal: tuple[float, ...]  # (x, y)
    r_goal: float
    box: tuple[float, ...] = (-6.0, 6.0, -5.0, 5.0)  # (x_min, x_max, y_min, y_max)
    road: Any = "auto"

    def intersection(self) -> IntersectionConfig | None:
        """The IntersectionConfig to draw, or None."""
        if self.road != "auto":
            return self.road
        if (getattr(self.test, "meta", None) or {}).get("source") == INTERSECTION_SOURCE:
            from cpjax.sim.intersection import IntersectionConfig

            return IntersectionConfig()
        return None


@dataclasses.dataclass(frozen=True)
class Closest:
    """An episode's closest approach to an agent, the robot and the agent moving linearly
    between samples (the continuous margin's geometry).

    Attributes:
      step: the mission time in steps (interval τ−1 plus the fraction s along it).
      agent: the agent's index; distance: centre to centre, m; margin: distance − ε.
      robot, other: f64[2] the two positions at that instant.
    """

    step: float
    agent: int
    distance: float
    margin: float
    robot: np.ndarray
    other: np.ndarray


def closest_approach(
    x: np.ndarray, agents: np.ndarray, valid: np.ndarray, margin_cont: np.ndarray, eps: float
) -> Closest | None:
    """Where the continuous margin is smallest: the interval is its argmin; inside it the
    instant is located on a grid of ``DENSE`` points (1/200 of a step).

    Args:
      x: f[T+1, ≥2] robot states; agents: f[T+1, N, 2]; valid: bool[T+1, N];
      margin_cont: f[T] the episode's continuous margin; eps: its safety distance.
    Returns None where no agent is ever present (no finite margin).
    """
    if not np.any(np.isfinite(margin_cont)):
        return None
    i = int(np.nanargmin(np.where(np.isfinite(margin_cont), margin_cont, np.nan)))
    s = np.linspace(0.0, 1.0, DENSE)[:, None]
    p = x[i, :2] + s * (x[i + 1, :2] - x[i, :2])  # [DENSE, 2]
    best = (np.inf, 0, 0.0, p[0], p[0])
    for j in range(agents.shape[1]):
        a, b = valid[i, j], valid[i + 1, j]
        if a and b:
            y = agents[i, j] + s * (agents[i + 1, j] - agents[i, j])
            d = np.linalg.norm(p - y, axis=1)
            k = int(np.argmin(d))
            cand = (float(d[k]), j, float(s[k, 0]), p[k], y[k])
        elif a or b:  # present at one end: that end alone, as the margin counts it
            end = 0 if a else DENSE - 1
            y = agents[i + (0 if a else 1), j]
            cand = (float(np.linalg.norm(p[end] - y)), j, float(s[end, 0]), p[end], y)
        else:
            continue
        if cand[0] < best[0]:
            best = cand
    d, j, frac, rp, yp = best
    return Closest(i + frac, j, d, d - eps, np.asarray(rp), np.asarray(yp))


@dataclasses.dataclass(frozen=True)
class _Episode:
    """One episode of one controller, sliced for drawing."""

    mode: str
    x: np.ndarray  # f[T+1, 4]
    agents: np.ndarray  # f[T+1, N, 2]
    valid: np.ndarray  # bool[T+1, N]
    cost: float
    closest: Closest | None
    verdict: str
    episodes: int
    H: int
    C: np.ndarray  # f[T, H] the radii it planned with (a region policy's, else the table's)


def _episode(scene: Scene, result, e: int) -> _Episode:
    from cpjax.episodes.metrics import verdict_of

    T = result.x.shape[1] - 1
    t0 = scene.test.t0
    agents = np.asarray(scene.test.pos[e, t0 : t0 + T + 1], np.float64)
    valid = np.asarray(scene.test.valid[e, t0 : t0 + T + 1])
    x = np.asarray(result.x[e], np.float64)
    closest = closest_approach(x, agents, valid, result.margin_cont[e], result.eps)
    return _Episode(
        result.mode,
        x,
        agents,
        valid,
        float(result.cost[e]),
        closest,
        verdict_of(result, scene.table).text,
        result.B,
        int(result.H or scene.table.H),
        np.asarray(scene.table.C if result.C_used is None else result.C_used[e], np.float64),
    )


def _predicted(scene: Scene, ep: _Episode, t: int, e: int):
    """The predictions Ŷ f[n, N, 2] and radii C f[n] the controller planned with at t:
    Ŷ_{t+κ|t}, C_{t+κ|t} (closed loop, κ ≤ min(H, T − t)) or Ŷ_{τ|0}, C_{τ|0}, τ > t
    (open loop)."""
    T = ep.x.shape[0] - 1
    t = min(t, T - 1)
    if ep.mode == Mode.CLOSED:
        n = max(min(T - t, ep.H, scene.table.H), 1)
        return scene.preds.pred[t, :n, :, :, e], ep.C[t, :n]
    return scene.preds.pred[0, t:T, :, :, e], ep.C[0, t:T]


def _draw_road(ax, road, box) -> None:
    from matplotlib.patches import Rectangle

    reach = max(abs(v) for v in box)
    lay = road.layout(reach=reach)
    for kind in ("road", "sidewalk"):
        face, edge = SURFACES[kind]
        for x0, x1, y0, y1 in lay[kind]:
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fc=face, ec=edge, lw=0.5, zorder=0))
    face, edge = CROSSWALK
    for x0, x1, y0, y1 in lay["crosswalk"]:
        stripes = "||" if (y1 - y0) < (x1 - x0) else "--"  # stripes along the walking way
        ax.add_patch(
            Rectangle(
                (x0, y0), x1 - x0, y1 - y0, fc=face, ec=edge, lw=0.5, hatch=stripes, zorder=0.5
            )
        )


def _draw(ax, scene: Scene, ep: _Episode, e: int, t: int, road) -> None:
    """The scene at mission step t: the robot's path so far and its heading, its plan
    (open loop) or later path (closed loop), the agents' paths so far, the predictions
    and regions planned with at t, the goal and the episode's closest approach."""
    from matplotlib.patches import Circle

    if road is not None:
        _draw_road(ax, road, scene.box)
    x = ep.x
    Yhat, C = _predicted(scene, ep, t, e)
    for j in range(ep.agents.shape[1]):
        if not ep.valid[t, j]:
            continue
        for k in range(len(C)):
            if np.isfinite(C[k]):
                ax.add_patch(Circle(Yhat[k, j], C[k], color=REGION, alpha=0.07, lw=0, zorder=1))
        ax.plot(Yhat[:, j, 0], Yhat[:, j, 1], "x-", color=PRED, ms=3, lw=0.6, zorder=3)
    for j in range(ep.agents.shape[1]):
        seen = ep.valid[: t + 1, j]
        past = ep.agents[: t + 1, j][seen]
        ax.plot(past[:, 0], past[:, 1], ".-", color="0.45", ms=2, lw=0.6, zorder=2)
        if ep.valid[t, j]:
            ax.plot(*ep.agents[t, j], "o", color=AGENT, ms=4, zorder=4)
    ax.plot(x[t:, 0], x[t:, 1], "--", color=PLAN, lw=1.0, zorder=3)
    ax.plot(x[: t + 1, 0], x[: t + 1, 1], "-", color=ROBOT, lw=1.2, zorder=4)
    heading = np.degrees(x[t, 2]) - 90.0  # the triangle's tip along θ
    ax.plot(*x[t, :2], marker=(3, 0, heading), color=ROBOT, ms=8, ls="none", zorder=5)
    gx, gy = scene.goal
    ax.add_patch(Circle((gx, gy), scene.r_goal, fill=False, color=GOAL, lw=1.2, zorder=3))
    ax.plot(*scene.goal, "*", color=GOAL, ms=6, zorder=3)
    c = ep.closest
    if c is not None:
        pts = np.stack([c.robot, c.other])
        ax.plot(pts[:, 0], pts[:, 1], "-", color=CLOSEST, lw=1.0, zorder=6)
        ax.plot(pts[:, 0], pts[:, 1], "x", color=CLOSEST, ms=6, mew=1.5, zorder=6)
    ax.set_xlim(scene.box[0], scene.box[1])
    ax.set_ylim(scene.box[2], scene.box[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)", fontsize=8)
    ax.set_ylabel("y (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    dt = scene.test.dt
    ax.set_title(f"t = {t} ({t * dt:.2f} s)", fontsize=9)


def _legend_handles(modes, road) -> list:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    plan = (
        "robot's plan (open loop: applied whole)"
        if tuple(modes) == (Mode.OPEN,)
        else "robot's later path (closed loop: driven)"
        if tuple(modes) == (Mode.CLOSED,)
        else "robot's plan (open) / later path (closed)"
    )
    h = [
        Line2D([], [], color=ROBOT, marker=(3, 0, -90), lw=1.2, label="robot: path, heading"),
        Line2D([], [], color=PLAN, ls="--", lw=1.0, label=plan),
        Line2D(
            [],
            [],
            color="0.45",
            marker="o",
            mfc=AGENT,
            mec=AGENT,
            ms=4,
            lw=0.6,
            label="agents: now and path so far",
        ),
        Line2D([], [], color=PRED, marker="x", ms=4, lw=0.6, label="predictions Ŷ"),
        Patch(color=REGION, alpha=0.3, label="regions C around Ŷ"),
        Line2D([], [], color=GOAL, marker="*", ls="none", mfc="none", ms=8, label="goal"),
        Line2D([], [], color=CLOSEST, marker="x", lw=1.0, label="closest approach (episode)"),
    ]
    if road is not None:
        h += [
            Patch(fc=SURFACES["road"][0], label="road"),
            Patch(fc=SURFACES["sidewalk"][0], ec=SURFACES["sidewalk"][1], label="sidewalk"),
            Patch(fc=CROSSWALK[0], ec=CROSSWALK[1], hatch="||", label="crosswalk"),
        ]
    return h


def _row_title(ep: _Episode, e: int, dt: float) -> str:
    head = f"{ep.mode} loop: verdict {ep.verdict} over {ep.episodes} episodes"
    c = ep.closest
    if c is None:
        return f"{head}; episode {e}: no agent present, J = {ep.cost:.0f}"
    what = "VIOLATION" if c.margin < 0 else "no violation"
    return (
        f"{head}; episode {e}: {what}, closest approach {c.distance:.2f} m "
        f"(margin {c.margin:+.2f} m) at t = {c.step:.1f} ({c.step * dt:.2f} s), J = {ep.cost:.0f}"
    )


def snapshots(
    T: int,
    goal: Sequence[float],
    r_goal: float,
    test: Trajectories,
    preds: Predictions,
    table: RegionTable,
    results: Mapping[str, BatchResult],
    e: int,
    path: str | Path,
    times: tuple[int, ...] = (4, 8, 15),
    box: tuple[float, float, float, float] = (-6, 6, -5, 5),
    modes: tuple[Mode, ...] = (Mode.CLOSED, Mode.OPEN),
    road: Any = "auto",
) -> None:
    """Episode e at the given times, one row per controller: closed loop (Ŷ_{τ|t},
    C_{τ|t}) on top, open loop (Ŷ_{τ|0}, C_{τ|0}) below, as in the paper's Fig. 3; each
    row names the controller's verdict and the episode's closest approach. ``road``: see
    :class:`Scene`."""
    plt = _plt()
    if max(times) >= T:  # a short mission: three evenly spaced steps instead
        times = (T // 4, T // 2, T - 1)
    scene = Scene(test, preds, table, tuple(goal), r_goal, tuple(box), road)
    inter = scene.intersection()
    w, h = box[1] - box[0], box[3] - box[2]
    panel = 4.0
    fig = plt.figure(
        figsize=(panel * len(times), (panel * h / w + 0.7) * len(modes) + 0.6),
        layout="constrained",
    )
    rows = np.atleast_1d(fig.subfigures(len(modes), 1))
    for sub, mode in zip(rows, modes, strict=True):
        ep = _episode(scene, results[mode], e)
        axes = np.atleast_1d(sub.subplots(1, len(times)))
        for ax, t in zip(axes, times, strict=True):
            _draw(ax, scene, ep, e, t, inter)
        sub.suptitle(_row_title(ep, e, test.dt), fontsize=9)
    fig.legend(
        handles=_legend_handles(tuple(modes), inter),
        loc="outside lower center",
        ncol=5,
        fontsize=7,
        frameon=False,
    )
    save_figure(fig, path, dpi=100)
    plt.close(fig)


def _single(scene: Scene, ep: _Episode, e: int, width: float):
    """A figure of one panel with the episode's title above and the legend at the right."""
    plt = _plt()
    inter = scene.intersection()
    w, h = scene.box[1] - scene.box[0], scene.box[3] - scene.box[2]
    legend, top, side = 2.3, 0.75, 0.55  # inches: the legend column, the title, the labels
    size = (width + legend + side, width * h / w + top + side)
    fig, ax = plt.subplots(figsize=size)
    fig.subplots_adjust(
        left=side / size[0],
        right=(side + width) / size[0],
        bottom=side / size[1],
        top=1 - top / size[1],
    )
    fig.suptitle(_row_title(ep, e, scene.test.dt).replace("; ", "\n"), fontsize=7)
    fig.legend(
        handles=_legend_handles((ep.mode,), inter),
        loc="center left",
        fontsize=6,
        bbox_to_anchor=((side + width + 0.1) / size[0], 0.5),
        frameon=False,
    )
    return plt, fig, ax, inter


def episode_snapshot(
    scene: Scene, result: BatchResult, e: int, path: str | Path, t: int | None = None
) -> Path:
    """One panel of episode e at step t (default: the start of the interval of its
    closest approach), titled with the controller's verdict, the episode's closest
    approach and its cost."""
    ep = _episode(scene, result, e)
    T = ep.x.shape[0] - 1
    if t is None:
        t = 0 if ep.closest is None else min(int(ep.closest.step), T - 1)
    plt, fig, ax, inter = _single(scene, ep, e, 4.0)
    _draw(ax, scene, ep, e, t, inter)
    save_figure(fig, path, dpi=80)
    plt.close(fig)
    return Path(path)


def episode_animation(
    scene: Scene,
    result: BatchResult,
    e: int,
    path: str | Path,
    dpi: int = 64,
    max_frames: int = 31,
) -> Path:
    """A GIF of episode e at 4 frames per second: one frame per step, or every k-th step
    where the mission has more than ``max_frames`` steps (each frame names its step).

    Each frame is drawn once, into the writer (``FuncAnimation.save`` drew it twice: once
    on the figure's canvas, once more into the writer; the GIF is the same bytes)."""
    from matplotlib.animation import PillowWriter

    ep = _episode(scene, result, e)
    T = ep.x.shape[0] - 1
    plt, fig, ax, inter = _single(scene, ep, e, 4.0)
    every = -(-(T + 1) // max_frames)  # ceil: the GIF's size grows with its frames
    writer = PillowWriter(fps=4)
    with atomic_path(path) as tmp, writer.saving(fig, tmp, dpi):
        for t in range(0, T + 1, every):
            ax.clear()
            _draw(ax, scene, ep, e, t, inter)
            writer.grab_frame()
    plt.close(fig)
    return Path(path)


def animation(
    T: int,
    goal: Sequence[float],
    r_goal: float,
    test: Trajectories,
    preds: Predictions,
    table: RegionTable,
    result: BatchResult,
    e: int,
    path: str | Path,
    box: tuple[float, float, float, float] = (-6, 6, -5, 5),
    road: Any = "auto",
) -> None:
    """A GIF of episode e under ``result``'s controller, one frame per step (T, the
    mission length, is the result's own: ``result.x`` holds T + 1 states)."""
    scene = Scene(test, preds, table, tuple(goal), r_goal, tuple(box), road)
    episode_animation(scene, result, e, path)


def orca_scenes(traj: Trajectories, radius: float, path: Path, count: int = 20) -> None:
    """The first ``count`` recordings (``pos f32[K, S, N, 2]``) of circle-crossing scenes
    in a grid of 5 columns: each pedestrian's history dotted, its mission solid, its start
    (o) and last sample (>) with its disc of ``radius``."""
    plt = _plt()
    count = min(count, traj.num_recordings)
    rows = -(-count // 5)
    fig, axes = plt.subplots(rows, 5, figsize=(15, 3 * rows), sharex=True, sharey=True)
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple"]
    pos = np.asarray(traj.pos)
    for k, ax in enumerate(np.ravel(axes)):
        if k >= count:
            ax.set_visible(False)
            continue
        for j in range(traj.num_agents):
            c = colors[j % len(colors)]
            p = pos[k, :, j]
            ax.plot(p[: traj.t0 + 1, 0], p[: traj.t0 + 1, 1], color=c, lw=1, ls=":")
            ax.plot(p[traj.t0 :, 0], p[traj.t0 :, 1], color=c, lw=1.5)
            ax.plot(*p[0], "o", color=c, ms=4)
            ax.plot(*p[-1], ">", color=c, ms=5)
            ax.add_patch(plt.Circle(p[-1], radius, color=c, alpha=0.2))
        ax.set_aspect("equal")
        ax.set_xlim(-5, 5)
        ax.set_ylim(-5, 5)
        ax.set_title(f"scene {k}", fontsize=9)
        ax.grid(alpha=0.3)
    fig.suptitle(
        f"ORCA circle crossing (scenario 1): dotted = {traj.t0} history samples, solid = "
        f"mission t = 0..{traj.num_steps - 1 - traj.t0}, Δ = {traj.dt:g} s; o start, > last "
        f"sample, disc = radius {radius:g} m"
    )
    fig.tight_layout()
    save_figure(fig, path, dpi=80)
    plt.close(fig)
