"""Calibration of the predicted mixtures: highest-density-region coverage against its level."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import run_cli, untrained_model, write_synthetic
from test_mdn import sample_known

from tdcr_mdn.mdn.calibration import calibration, calibration_summary, hdr_coverage
from tdcr_mdn.mdn.data import ConfigurationPoints
from tdcr_mdn.mdn.trained import TrainedModel, save_model

LIMITS = np.array([[-0.01, 0.04], [-0.01, 0.04]])


def untrained(components: int, seed: int = 3) -> TrainedModel:
    return untrained_model(LIMITS, components, seed=seed, scale=(0.02, 0.02, 0.02))


def clouds(model: TrainedModel, displacements: np.ndarray, count: int, widen: float, rng):
    """Configuration points drawn from the model's own mixture (K = 1 when widen != 1: each
    point's deviation from the component's mean is scaled by widen)."""
    blocks = []
    for d in displacements:
        drawn = model.gmm(d).sample(count, rng)
        if widen != 1.0:
            mean = model.gmm(d).means[0]
            drawn = mean + widen * (drawn - mean)
        blocks.append(drawn)
    n = len(displacements)
    return ConfigurationPoints(
        np.arange(n),
        displacements,
        np.concatenate(blocks).astype(np.float32),
        np.arange(n) * count,
        np.full(n, count),
    )


def test_points_drawn_from_the_mixture_itself_are_calibrated():
    model = untrained(3)
    rng = np.random.default_rng(0)
    d = rng.uniform(LIMITS[:, 0], LIMITS[:, 1], (8, 2))
    data = clouds(model, d, 3000, 1.0, rng)
    result = calibration(model, data, rng, samples=6000, points_per_configuration=3000)
    assert result["levels"] == pytest.approx(np.arange(1, 10) / 10)
    # Monte Carlo only: about 0.5 / sqrt(6000) + 0.5 / sqrt(8 x 3000) per level
    assert result["calibration_error"] < 0.015
    assert result["configurations"] == 8


def test_a_mixture_twice_too_narrow_is_caught_with_the_chi_square_answer():
    from scipy.stats import chi2

    model = untrained(1)
    rng = np.random.default_rng(1)
    d = rng.uniform(LIMITS[:, 0], LIMITS[:, 1], (6, 2))
    data = clouds(model, d, 3000, 2.0, rng)  # the robot spreads twice the predicted std
    coverage = hdr_coverage(model, data, rng, samples=6000, points_per_configuration=3000)
    summary = calibration_summary(coverage)
    levels = np.array(summary["levels"])
    # alpha-region of N(0, S) is a chi-square ball; points of N(0, 4 S) fall in with
    # P(chi2_3 <= q_alpha / 4)
    expected = chi2.cdf(chi2.ppf(levels, 3) / 4, 3)
    np.testing.assert_allclose(summary["observed"], expected, atol=0.03)
    assert summary["calibration_error"] > 0.25
    assert np.all(np.array(summary["observed"]) < levels)  # below the diagonal: too narrow


def test_the_evaluate_command_prints_the_calibration(tmp_path):
    d = np.random.default_rng(5).uniform(-0.01, 0.04, (12, 2))
    write_synthetic(tmp_path / "ds", d, sample_known, 80)
    save_model(untrained(2), tmp_path / "model")
    command = [
        "evaluate",
        "--model",
        str(tmp_path / "model"),
        "--dataset",
        str(tmp_path / "ds"),
        "--calibration-samples",
        "500",
        "--calibration-points",
        "50",
    ]
    out = run_cli(*command)
    assert out.returncode == 0, out.stderr
    calibration_json = json.loads(out.stdout)["calibration"]
    assert set(calibration_json) >= {"levels", "observed", "calibration_error"}
    assert len(calibration_json["observed"]) == 9
    assert 0.0 <= calibration_json["calibration_error"] <= 1.0
    again = run_cli(*command)
    assert json.loads(again.stdout)["calibration"] == calibration_json  # seeded
