"""Figures of the robot model: backbone shapes, tendon tension curves, the tip workspace."""

from __future__ import annotations

from typing import Any

import numpy as np

from tdcr_mdn.figures import plt
from tdcr_mdn.robot import CosseratRod
from tdcr_mdn.timing import uniform_configurations


def robot_model_summary(
    rod: CosseratRod, pull_fractions: list[float], workspace_samples: int, seed: int
) -> dict[str, Any]:
    """Solves behind the overview figure: each tendon pulled alone (the others given full
    slack) at fractions of its displacement range, a tension-displacement sweep per tendon, and
    the tips of random configurations. All lengths in m, tensions in N."""
    spec = rod.spec
    limits = spec.displacement_limits
    slack = limits[:, 0]
    pulls = []
    sweeps = []
    for i in range(spec.n_tendons):
        for fraction in pull_fractions:
            q = slack.copy()
            q[i] = limits[i, 1] * fraction
            shape = rod.solve_displacements(q)
            pulls.append(
                {
                    "tendon": i,
                    "fraction": fraction,
                    "displacements": q.tolist(),
                    "tensions": shape.tensions.tolist(),
                    "positions": shape.positions.tolist(),
                }
            )
        grid = np.linspace(0.0, limits[i, 1], 41)
        previous = None
        tension = []
        for value in grid:
            q = slack.copy()
            q[i] = value
            previous = rod.solve_displacements(q, warm_start=previous)
            tension.append(float(previous.tensions[i]))
        sweeps.append({"tendon": i, "displacement": grid.tolist(), "tension": tension})
    rng = np.random.default_rng(seed)
    tips = []
    saturated = 0
    for q in uniform_configurations(limits, workspace_samples, rng):
        shape = rod.solve_displacements(q)
        tips.append(shape.tip.tolist())
        saturated += bool(np.any(shape.tensions >= spec.max_tensions))
    return {
        "robot": spec.source,
        "pulls": pulls,
        "tension_sweeps": sweeps,
        "workspace_tips": tips,
        "workspace_fraction_at_max_tension": saturated / max(workspace_samples, 1),
        "seed": seed,
    }


def plot_robot_model_summary(summary: dict[str, Any], path: str) -> None:
    """Three panels: shapes in 3-D, tension against displacement, the tip workspace."""
    fig = plt.figure(figsize=(15, 5))
    ax3d = fig.add_subplot(1, 3, 1, projection="3d")
    colours = plt.get_cmap("tab10")
    for pull in summary["pulls"]:
        p = np.array(pull["positions"]) * 1e3
        label = f"tendon {pull['tendon'] + 1}" if pull["fraction"] == 1.0 else None
        ax3d.plot(
            p[:, 0],
            p[:, 1],
            p[:, 2],
            color=colours(pull["tendon"]),
            alpha=0.35 + 0.65 * pull["fraction"],
            label=label,
        )
    ax3d.set(
        xlabel="x (mm)",
        ylabel="y (mm)",
        zlabel="z (mm)",
        title="Each tendon pulled alone (others slack)",
    )
    ax3d.legend(loc="upper left", fontsize="small")
    everything = np.concatenate([np.array(p["positions"]) for p in summary["pulls"]]) * 1e3
    ax3d.set_box_aspect(np.ptp(everything, axis=0) + 1e-9)  # equal scale on every axis

    ax = fig.add_subplot(1, 3, 2)
    for sweep in summary["tension_sweeps"]:
        ax.plot(
            np.array(sweep["displacement"]) * 1e3,
            sweep["tension"],
            color=colours(sweep["tendon"]),
            label=f"tendon {sweep['tendon'] + 1}",
        )
    ax.set(
        xlabel="commanded displacement (mm)",
        ylabel="tension (N)",
        title="Tension needed (flat = max_tension reached)",
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")

    ax = fig.add_subplot(1, 3, 3)
    tips = np.array(summary["workspace_tips"]) * 1e3
    scatter = ax.scatter(tips[:, 0], tips[:, 1], c=tips[:, 2], s=4, cmap="viridis")
    fig.colorbar(scatter, ax=ax, label="tip z (mm)")
    ax.set(
        xlabel="tip x (mm)",
        ylabel="tip y (mm)",
        aspect="equal",
        title=f"Tips of {len(tips)} random configurations\n"
        f"({100 * summary['workspace_fraction_at_max_tension']:.0f}% with a tendon at "
        "max_tension)",
    )
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
