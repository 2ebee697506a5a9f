"""Calibration of the predicted mixtures: do they cover the robot's real points as they claim?

For a level alpha, the mixture's alpha highest-density region (HDR) is the smallest region
holding probability alpha: {x : log p(x | d) >= t_alpha}, with t_alpha the (1 - alpha)
quantile of log p over points drawn from the mixture itself (a Monte Carlo estimate; with S
samples its coverage error is about sqrt(alpha (1 - alpha) / S)). A calibrated model puts a
fraction alpha of the configuration's measured points inside it; the mean absolute gap over the
levels 0.1 .. 0.9 is the calibration error (0 for a perfect model, up to about 0.5). A mixture
too narrow leaves fewer points inside than alpha (observed below the diagonal), one too wide
more. The paper claims uncertainty-aware kinematics; this measures whether the spread is right.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from tdcr_mdn.mdn.data import ConfigurationPoints
    from tdcr_mdn.mdn.trained import TrainedModel

LEVELS = tuple(round(0.1 * i, 1) for i in range(1, 10))
BATCH = 32  # configurations per network call


def hdr_coverage(
    model: TrainedModel,
    data: ConfigurationPoints,
    rng: np.random.Generator,
    samples: int,
    points_per_configuration: int,
    levels: tuple[float, ...] = LEVELS,
) -> dict[str, Any]:
    """(C, L) fraction of each configuration's points inside the mixture's HDR at each level,
    as ``observed_per_configuration``, with ``levels`` and ``config_ids``: ``samples`` mixture
    samples per configuration set each threshold, against ``points_per_configuration``
    measured points drawn from its cloud (the config's evaluation.calibration)."""
    levels_array = np.asarray(levels, dtype=float)
    observed = np.empty((len(data), len(levels_array)))
    for first in range(0, len(data), BATCH):
        rows = np.arange(first, min(first + BATCH, len(data)))
        displacements = data.displacements[rows]
        drawn = np.stack([g.sample(samples, rng) for g in model.mixtures(displacements)])
        thresholds = np.quantile(
            model.log_density(displacements, drawn), 1.0 - levels_array, axis=1
        ).T  # (B, L)
        measured = data.sample(rows, points_per_configuration, rng)
        log_p = model.log_density(displacements, measured)  # (B, P)
        observed[rows] = (log_p[:, :, None] >= thresholds[:, None, :]).mean(axis=1)
    return {
        "levels": levels_array,
        "config_ids": data.config_ids,
        "observed_per_configuration": observed,
    }


def calibration_summary(coverage: dict[str, Any]) -> dict[str, Any]:
    """The JSON object of one split: levels, observed (the mean over configurations),
    calibration_error (mean |observed - level|), and the spread over configurations."""
    levels = coverage["levels"]
    per_configuration = coverage["observed_per_configuration"]
    observed = per_configuration.mean(axis=0)
    errors = np.abs(per_configuration - levels[None, :]).mean(axis=1)
    return {
        "levels": levels.tolist(),
        "observed": observed.tolist(),
        "calibration_error": float(np.abs(observed - levels).mean()),
        "configurations": len(per_configuration),
        # each configuration's own mean gap: a calibrated average can hide per-shape errors
        "per_configuration_error_median": float(np.median(errors)),
        "observed_p10": np.quantile(per_configuration, 0.1, axis=0).tolist(),
        "observed_p90": np.quantile(per_configuration, 0.9, axis=0).tolist(),
    }


def calibration(
    model: TrainedModel,
    data: ConfigurationPoints,
    rng: np.random.Generator,
    samples: int,
    points_per_configuration: int,
) -> dict[str, Any]:
    """:func:`calibration_summary` of :func:`hdr_coverage`, with the sampling settings."""
    summary = calibration_summary(hdr_coverage(model, data, rng, samples, points_per_configuration))
    summary.update(samples=samples, points_per_configuration=points_per_configuration)
    return summary
