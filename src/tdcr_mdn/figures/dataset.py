"""Figures of the processed dataset: the paper's Fig. 3, and how the geometry spreads."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from tdcr_mdn.figures import plt


def capture_tips(points: pd.DataFrame, count: int = 30) -> pd.DataFrame:
    """A tip estimate per capture: the mean of its ``count`` points farthest from the base
    (the robot's base is the origin; its tip is its farthest part), m."""
    xyz = points[["x", "y", "z"]].to_numpy(dtype=np.float32)
    capture = points["capture_id"].to_numpy()
    order = np.lexsort((np.einsum("ij,ij->i", xyz, xyz), capture))  # by capture, then distance
    ids, first, counts = np.unique(capture[order], return_index=True, return_counts=True)
    last = first + counts  # the farthest points of each capture end its run
    take = np.minimum(counts, count)
    rows = np.repeat(last - take, take) + (
        np.arange(take.sum()) - np.repeat(np.cumsum(take) - take, take)
    )
    sums = np.add.reduceat(xyz[order[rows]].astype(np.float64), np.cumsum(take) - take, axis=0)
    tips = sums / take[:, None]
    config = points["config_id"].to_numpy()[order[first]]
    return pd.DataFrame(
        {"capture_id": ids, "config_id": config, "x": tips[:, 0], "y": tips[:, 1], "z": tips[:, 2]}
    )


def spread_summary(tips: pd.DataFrame) -> dict[str, Any]:
    """Per configuration, the largest distance between its captures' tips, mm."""
    spreads = []
    for _, group in tips.groupby("config_id"):
        t = group[["x", "y", "z"]].to_numpy()
        if len(t) > 1:
            spreads.append(np.max(np.linalg.norm(t[:, None] - t[None], axis=-1)) * 1e3)
    spreads = np.array(spreads)
    return {
        "configurations": len(spreads),
        "tip_spread_mm": {
            "median": float(np.median(spreads)),
            "p10": float(np.percentile(spreads, 10)),
            "p90": float(np.percentile(spreads, 90)),
            "max": float(spreads.max()),
        },
        "spreads_mm": spreads.tolist(),
    }


def _scatter3d(ax, xyz: np.ndarray, colours, title: str) -> None:
    ax.scatter(
        xyz[:, 0] * 1e3, xyz[:, 1] * 1e3, xyz[:, 2] * 1e3, c=colours, s=0.5, depthshade=False
    )
    ax.set(xlabel="x (mm)", ylabel="y (mm)", zlabel="z (mm)", title=title)
    span = np.ptp(xyz, axis=0).max() * 1e3 / 2 + 5
    centre = xyz.mean(axis=0) * 1e3
    for axis, c in zip("xyz", centre, strict=True):
        getattr(ax, f"set_{axis}lim")(c - span, c + span)


def plot_fig3(
    configurations: pd.DataFrame,
    points: pd.DataFrame,
    config_id: int,
    path: str,
    max_points: int = 40_000,
    seed: int = 0,
) -> None:
    """Fig. 3: one capture's cloud at a configuration beside the concatenation of all of its
    captures (coloured by capture)."""
    rng = np.random.default_rng(seed)
    cloud = points[points["config_id"] == config_id]
    captures = np.unique(cloud["capture_id"])
    one = cloud[cloud["capture_id"] == captures[0]]
    if len(cloud) > max_points:
        cloud = cloud.iloc[np.sort(rng.choice(len(cloud), max_points, replace=False))]
    row = configurations.set_index("config_id").loc[config_id]
    d = [row[c] * 1e3 for c in configurations.columns if c[:1] == "d" and c[1:].isdigit()]
    fig = plt.figure(figsize=(12, 6))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    _scatter3d(
        ax,
        one[["x", "y", "z"]].to_numpy(),
        "tab:blue",
        f"One capture (capture {captures[0]}): {len(one)} points",
    )
    ax = fig.add_subplot(1, 2, 2, projection="3d")
    index = np.searchsorted(captures, cloud["capture_id"].to_numpy())
    _scatter3d(
        ax,
        cloud[["x", "y", "z"]].to_numpy(),
        plt.get_cmap("tab10")(index % 10),
        f"All {len(captures)} captures concatenated",
    )
    fig.suptitle(
        f"Configuration {config_id} ({row['split']}): d = "
        + ", ".join(f"{v:.1f}" for v in d)
        + " mm"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_spread(
    tips: pd.DataFrame, summary: dict[str, Any], path: str, shown: int = 60, seed: int = 0
) -> None:
    """Tip estimates of the captures of some configurations (top view), and the histogram of
    the per-configuration spread."""
    rng = np.random.default_rng(seed)
    configs = np.unique(tips["config_id"])
    chosen = rng.choice(configs, min(shown, len(configs)), replace=False)
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.5))
    cmap = plt.get_cmap("tab20")
    for k, config_id in enumerate(chosen):
        group = tips[tips["config_id"] == config_id]
        axes[0].scatter(group["x"] * 1e3, group["y"] * 1e3, s=8, color=cmap(k % 20))
    axes[0].set(
        xlabel="tip x (mm)",
        ylabel="tip y (mm)",
        aspect="equal",
        title=f"Capture tips of {len(chosen)} configurations (one colour each)",
    )
    axes[0].grid(alpha=0.3)
    spreads = summary["spreads_mm"]
    axes[1].hist(spreads, bins=40, color="tab:gray")
    s = summary["tip_spread_mm"]
    axes[1].set(
        xlabel="largest distance between a configuration's capture tips (mm)",
        ylabel="configurations",
        title=f"Spread over {summary['configurations']} configurations: median "
        f"{s['median']:.1f} mm, 90% below {s['p90']:.1f} mm",
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
