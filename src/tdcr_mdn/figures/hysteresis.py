"""The simulated robot's hysteresis: triangle-wave loops and the spread of arrivals."""

from __future__ import annotations

from typing import Any

import numpy as np

from tdcr_mdn.figures import plt
from tdcr_mdn.robot import CosseratRod
from tdcr_mdn.robot.stochastic import RobotEffects, arrival_spread, triangle_wave_response


def hysteresis_summary(
    rod: CosseratRod, effects: RobotEffects, amplitude_fraction: float, starts: int, seed: int
) -> dict[str, Any]:
    """Loops for the first straight tendon and for the last tendon (the helical one on the
    paper's robot) over [0, amplitude_fraction * upper limit], and the tips reached at one
    configuration from ``starts`` random starts. Lengths in m."""
    limits = rod.spec.displacement_limits
    loops = []
    for tendon in sorted({0, rod.spec.n_tendons - 1}):
        high = amplitude_fraction * limits[tendon, 1]
        response = triangle_wave_response(rod, effects, tendon, 0.0, high)
        loops.append(
            {
                "tendon": tendon,
                "commanded": response["commanded"].tolist(),
                "tip": response["tip"].tolist(),
            }
        )
    target = np.clip(0.25 * limits[:, 1], limits[:, 0], limits[:, 1])
    target[1:] = limits[1:, 0] + 0.3 * (limits[1:, 1] - limits[1:, 0])
    tips = arrival_spread(rod, effects, target, starts, np.random.default_rng(seed))
    centred = tips - tips.mean(axis=0)
    return {
        "loops": loops,
        "arrival_target": target.tolist(),
        "arrival_tips": tips.tolist(),
        "arrival_rms_mm": float(np.sqrt((centred**2).sum(axis=1).mean()) * 1e3),
        "arrival_max_pairwise_mm": float(
            np.max(np.linalg.norm(tips[:, None] - tips[None, :], axis=-1)) * 1e3
        ),
    }


def plot_hysteresis(summary: dict[str, Any], path: str) -> None:
    """Tip against commanded displacement per loop, and the arrival scatter (top view)."""
    loops = summary["loops"]
    fig, axes = plt.subplots(1, len(loops) + 1, figsize=(5 * (len(loops) + 1), 4.5))
    for ax, loop in zip(axes, loops, strict=False):
        commanded = np.array(loop["commanded"]) * 1e3
        tip = np.array(loop["tip"]) * 1e3
        lateral = np.linalg.norm(tip[:, :2], axis=1)
        # colour each sample by the direction the tendon moved to reach it
        rising = np.concatenate([[True], np.diff(commanded) >= 0])
        ax.plot(np.where(rising, commanded, np.nan), lateral, "-o", ms=2, label="pulling")
        ax.plot(np.where(rising, np.nan, commanded), lateral, "-o", ms=2, label="releasing")
        ax.set(
            xlabel=f"tendon {loop['tendon'] + 1} commanded displacement (mm)",
            ylabel="tip distance from the axis (mm)",
            title=f"Triangle wave on tendon {loop['tendon'] + 1}",
        )
        ax.grid(alpha=0.3)
        ax.legend()
    ax = axes[-1]
    tips = np.array(summary["arrival_tips"]) * 1e3
    ax.scatter(tips[:, 0], tips[:, 1], s=12, c=tips[:, 2], cmap="viridis")
    ax.set(
        xlabel="tip x (mm)",
        ylabel="tip y (mm)",
        aspect="equal",
        title=f"{len(tips)} arrivals at one configuration\n"
        f"rms {summary['arrival_rms_mm']:.1f} mm, "
        f"max spread {summary['arrival_max_pairwise_mm']:.1f} mm",
    )
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
