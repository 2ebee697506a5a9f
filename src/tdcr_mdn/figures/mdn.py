"""Figures of the mixture density network: Fig. 4 (test NLL against K) and Fig. 5 (samples of
the GMM beside the ground-truth cloud)."""

from __future__ import annotations

from typing import Any

import numpy as np

from tdcr_mdn.figures import plt
from tdcr_mdn.mdn.data import ConfigurationPoints
from tdcr_mdn.mdn.train import TrainedModel


def plot_fig4(results: list[dict[str, Any]], selection: dict[str, Any], path: str) -> None:
    """Test NLL per K, one line per combination of swept settings; collapsed models marked."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for combo in sorted({r["combination"] for r in results}):
        rows = sorted(
            (r for r in results if r["combination"] == combo), key=lambda r: r["components"]
        )
        ks = [r["components"] for r in rows]
        ax.plot(ks, [r["test_nll"] for r in rows], "-o", label=combo)
        bad = [r for r in rows if r["collapse"]["collapsed"] > 0]
        if bad:
            ax.scatter(
                [r["components"] for r in bad],
                [r["test_nll"] for r in bad],
                s=140,
                facecolors="none",
                edgecolors="tab:red",
                linewidths=2,
                label="mode collapse"
                if combo == sorted({r["combination"] for r in results})[0]
                else None,
            )
    ax.axvline(
        selection["components"],
        color="tab:green",
        ls="--",
        label=f"chosen K = {selection['components']}",
    )
    ax.set(
        xlabel="mixture components K",
        ylabel="test NLL (nats per point, m)",
        title="Fig. 4: test NLL against the number of components",
    )
    ax.set_xticks(sorted({r["components"] for r in results}))
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_fig5(
    model: TrainedModel, test: ConfigurationPoints, path: str, samples: int, seed: int
) -> list[int]:
    """GMM samples (red) beside the ground truth (blue) at two test configurations, the same
    views for both; returns the config ids shown."""
    rng = np.random.default_rng([seed, 5])
    rows = np.sort(rng.choice(len(test), size=min(2, len(test)), replace=False))
    fig = plt.figure(figsize=(12, 5.5 * len(rows)))
    for i, row in enumerate(rows):
        truth = test.points[test.start[row] : test.start[row] + test.count[row]].astype(float)
        if len(truth) > samples:
            truth = truth[rng.choice(len(truth), samples, replace=False)]
        drawn = model.sample(test.displacements[row], samples, rng)
        lo = np.minimum(truth.min(0), np.percentile(drawn, 1, axis=0)) * 1e3
        hi = np.maximum(truth.max(0), np.percentile(drawn, 99, axis=0)) * 1e3
        centre, half = (lo + hi) / 2, (hi - lo).max() / 2 + 5
        for j, (cloud, colour, name) in enumerate(
            [(truth, "tab:blue", "ground truth"), (drawn, "tab:red", "GMM samples")]
        ):
            ax = fig.add_subplot(len(rows), 2, 2 * i + j + 1, projection="3d")
            ax.scatter(*(cloud * 1e3).T, s=0.3, c=colour, depthshade=False)
            for axis, c in zip("xyz", centre, strict=True):
                getattr(ax, f"set_{axis}lim")(c - half, c + half)
            ax.view_init(elev=20, azim=-60)
            d = ", ".join(f"{v * 1e3:.1f}" for v in test.displacements[row])
            ax.set(
                xlabel="x (mm)",
                ylabel="y (mm)",
                zlabel="z (mm)",
                title=f"config {test.config_ids[row]}: {name}\nd = {d} mm",
            )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [int(test.config_ids[r]) for r in rows]


def plot_sweep(results: list[dict[str, Any]], path: str) -> list[str]:
    """Test NLL against every swept training setting (those whose value differs between the
    models, K always among them), one panel each, every model a point; returns the settings."""
    keys = sorted({k for r in results for k in r["settings"]}, key=lambda k: (k != "components", k))
    swept = [k for k in keys if len({repr(r["settings"][k]) for r in results}) > 1] or [
        "components"
    ]
    fig, axes = plt.subplots(1, len(swept), figsize=(4.5 * len(swept), 4), squeeze=False)
    combos = sorted({r["combination"] for r in results})
    for ax, key in zip(axes[0], swept, strict=True):
        for i, combo in enumerate(combos):
            rows = [r for r in results if r["combination"] == combo]
            ax.scatter(
                [r["settings"][key] for r in rows],
                [r["test_nll"] for r in rows],
                color=f"C{i % 10}",
                label=combo if key == swept[0] else None,
            )
        values = sorted({r["settings"][key] for r in results})
        if (
            all(isinstance(v, float) for v in values)
            and values[0] > 0
            and values[-1] / values[0] > 20
        ):
            ax.set_xscale("log")
        ax.set(xlabel=key, ylabel="test NLL (nats per point, m)", title=f"test NLL against {key}")
        ax.grid(alpha=0.3)
    if len(combos) > 1:
        axes[0][0].legend(fontsize="x-small")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return swept
