"""Figures of planning: Fig. 6 (the environment, outside and inside, with the robot at its home
configuration) and Fig. 7 (the collision bound through the Bayesian optimisation)."""

from __future__ import annotations

from typing import Any

import numpy as np

from tdcr_mdn.figures import plt
from tdcr_mdn.planning.environment import Environment


def _equal_axes(ax, points: np.ndarray) -> None:
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2
    for axis, c in zip("xyz", centre, strict=True):
        getattr(ax, f"set_{axis}lim")(c - half, c + half)
    ax.set(xlabel="x (mm)", ylabel="y (mm)", zlabel="z (mm)")


def plot_fig6(
    environment: Environment,
    robot_points: np.ndarray,
    path: str,
    paths: dict[str, np.ndarray] | None = None,
) -> None:
    """Left: the environment from outside, the insertion point (the robot's base) in red;
    right: the inside, the near half cut away, with the robot's point cloud (m, base frame) at
    its home configuration in blue and, if given, tip paths (name -> (N, 3), m)."""
    vertices = environment.vertices * 1e3
    triangles = environment.triangles
    fig = plt.figure(figsize=(13, 6))
    outside = fig.add_subplot(1, 2, 1, projection="3d")
    outside.plot_trisurf(*vertices.T, triangles=triangles, color="tan", alpha=0.9, linewidth=0)
    outside.scatter([0], [0], [0], s=120, facecolors="none", edgecolors="red", linewidths=2)
    _equal_axes(outside, vertices)
    outside.view_init(elev=15, azim=-60)
    outside.set_title("Fig. 6 (top): the environment from outside; red: insertion point")

    inside = fig.add_subplot(1, 2, 2, projection="3d")
    centroids = vertices[triangles].mean(axis=1)
    view = np.array([np.cos(np.radians(-60)), np.sin(np.radians(-60))])  # towards the viewer
    far = centroids[:, :2] @ view < vertices[:, :2].mean(axis=0) @ view
    inside.plot_trisurf(
        *vertices.T,
        triangles=triangles[far],
        color="tan",
        alpha=0.35,
        linewidth=0.1,
        edgecolor="sienna",
    )
    points = robot_points * 1e3
    inside.scatter(
        *points.T, s=0.5, c="tab:blue", depthshade=False, label="robot at home (GMM samples)"
    )
    inside.scatter([0], [0], [0], s=120, facecolors="none", edgecolors="red", linewidths=2)
    for (name, tips), colour in zip(
        (paths or {}).items(), ("tab:orange", "tab:green"), strict=False
    ):
        inside.plot(*(tips * 1e3).T, "-o", ms=2, color=colour, label=f"tip path, {name}")
    _equal_axes(inside, vertices)
    inside.view_init(elev=15, azim=-60)
    inside.set_title("Fig. 6 (bottom): inside, near half cut away")
    inside.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_fig7(report: dict[str, Any], path: str) -> None:
    """Left: the trajectory's bound against the BO iteration, with the Monte Carlo estimates
    (and their intervals) of the nominal and the optimised trajectory; right: the per-state
    bounds of both trajectories."""
    history = report["history"]
    fig, (left, right) = plt.subplots(1, 2, figsize=(13, 4.6))
    iterations = [0] + [h["iteration"] for h in history]
    bounds = [report["nominal"]["bound"]] + [h["trajectory_bound"] for h in history]
    left.step(iterations, np.array(bounds) * 100, where="post", lw=2, label="bound (Eq. 10)")
    for name, x in (("nominal", 0), ("optimised", iterations[-1])):
        mc = report[name]["monte_carlo"]
        left.errorbar(
            [x],
            [mc["estimate"] * 100],
            yerr=[[100 * (mc["estimate"] - mc["low"])], [100 * (mc["high"] - mc["estimate"])]],
            fmt="s",
            capsize=5,
            color="tab:red",
            label="Monte Carlo (95% interval)" if name == "nominal" else None,
        )
    left.set(
        xlabel="Bayesian optimisation iteration",
        ylabel="probability of collision (%)",
        title=f"Fig. 7: bound {100 * report['nominal']['bound']:.1f}% -> "
        f"{100 * report['optimised']['bound']:.1f}%",
        ylim=(0, None),
    )
    left.grid(alpha=0.3)
    left.legend(fontsize=8)
    for name, style in (("nominal", "-o"), ("optimised", "-s")):
        per_state = np.array(report["trajectories"][name]["bounds"])
        right.semilogy(
            np.arange(len(per_state)), np.maximum(per_state, 1e-9), style, ms=3, label=name
        )
    right.set(xlabel="state along the trajectory", ylabel="state bound (Eq. 9)", title="Per state")
    right.grid(alpha=0.3, which="both")
    right.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
