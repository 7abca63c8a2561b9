"""Figures of the reproductions (matplotlib, Agg): score histograms with C lines (the
paper's Fig. 2), snapshots of an episode (Fig. 3 / Fig. 5) and a GIF of one episode."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cpjax.io import atomic_path, save_figure


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def score_histograms(
    scores: np.ndarray, C_by_T: dict, path: Path, t: int = 10, taus=(15, 18), dt: float = 0.125
) -> None:
    """Histograms of R_{τ|t} over the calibration set for τ ∈ taus at step t, with the
    region C_{τ|t} for several mission lengths T (δ̄ = δ/T): scores f[K, T, H]."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(taus), figsize=(5 * len(taus), 3.4))
    for ax, tau in zip(np.atleast_1d(axes), taus, strict=True):
        k = tau - t
        R = scores[:, t, k - 1]
        ax.hist(R, bins=60, color="0.6")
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


def _draw(ax, x, agents, valid, Yhat, C, t, goal, r_goal, title, box):
    from matplotlib.patches import Circle

    ax.plot(x[: t + 1, 0], x[: t + 1, 1], "^-", color="tab:blue", ms=4, lw=1, label="robot")
    for j in range(agents.shape[1]):
        seen = valid[: t + 1, j]
        ax.plot(agents[: t + 1, j, 0][seen], agents[: t + 1, j, 1][seen], "k*", ms=4)
        if valid[t, j]:
            ax.plot(Yhat[:, j, 0], Yhat[:, j, 1], "r*", ms=3)
            for k in range(len(C)):
                if np.isfinite(C[k]):
                    ax.add_patch(Circle(Yhat[k, j], C[k], color="g", alpha=0.06, lw=0))
    ax.add_patch(Circle(goal, r_goal, fill=False, color="b"))
    ax.set_xlim(box[0], box[1])
    ax.set_ylim(box[2], box[3])
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)


def snapshots(
    T,
    goal,
    r_goal,
    test,
    preds,
    table,
    results,
    e,
    path,
    times=(4, 8, 15),
    box=(-6, 6, -5, 5),
    modes=("closed", "open"),
):
    """Robot, agents (black stars), predictions (red) and regions (green) at the given
    times of episode e; closed loop (Ŷ_{τ|t}, C_{τ|t}) on top, open loop (Ŷ_{τ|0}, C_{τ|0})
    below, as in the paper's Fig. 3."""
    plt = _plt()
    if max(times) >= T:  # a short mission: three evenly spaced steps instead
        times = (T // 4, T // 2, T - 1)
    t0 = test.t0
    agents = np.asarray(test.pos[e, t0 : t0 + T + 1])
    valid = np.asarray(test.valid[e, t0 : t0 + T + 1])
    fig, axes = plt.subplots(len(modes), len(times), figsize=(4 * len(times), 3.5 * len(modes)))
    axes = np.atleast_2d(axes)
    for row, mode in enumerate(modes):
        r = results[mode]
        for col, t in enumerate(times):
            if mode == "closed":
                n = min(T - t, table.H)
                Yhat, C = preds.pred[t, :n, :, :, e], table.C[t, :n]
            else:
                Yhat, C = preds.pred[0, t:T, :, :, e], table.C[0, t:T]
            title = f"{mode} loop, t = {t} (J = {r.cost[e]:.0f})"
            _draw(
                axes[row, col],
                r.x[e],
                agents,
                valid,
                Yhat,
                C,
                t,
                goal,
                r_goal,
                title,
                box,
            )
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)


def animation(T, goal, r_goal, test, preds, table, result, e, path, box=(-6, 6, -5, 5)) -> None:
    """A GIF of episode e under the closed loop (one frame per step)."""
    plt = _plt()
    from matplotlib.animation import FuncAnimation, PillowWriter

    t0 = test.t0
    agents = np.asarray(test.pos[e, t0 : t0 + T + 1])
    valid = np.asarray(test.valid[e, t0 : t0 + T + 1])
    fig, ax = plt.subplots(figsize=(4.5, 4))

    def frame(t):
        ax.clear()
        n = T - t
        Yhat = preds.pred[min(t, T - 1), : max(n, 1), :, :, e]
        C = table.C[min(t, T - 1), : max(n, 1)]
        _draw(
            ax,
            result.x[e],
            agents,
            valid,
            Yhat,
            C,
            t,
            goal,
            r_goal,
            f"closed loop, t = {t}",
            box,
        )

    anim = FuncAnimation(fig, frame, frames=T + 1)
    with atomic_path(path) as tmp:
        anim.save(tmp, writer=PillowWriter(fps=4), dpi=60)
    plt.close(fig)
