"""The compiled forward passes against the torch model: the network's outputs and its SiLU."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import schema_section

from tdcr_mdn.errors import TdcrError
from tdcr_mdn.mdn.model import (
    MixtureDensityNetwork,
)
from tdcr_mdn.mdn.settings import TrainSettings
from tdcr_mdn.mdn.trained import TrainedModel

LIMITS = [[-0.01, 0.04], [-0.01, 0.04]]


@pytest.mark.parametrize("hidden, components", [(32, 4), (30, 3)])
def test_the_compiled_forward_pass_equals_the_torch_model(hidden, components):
    from tdcr_mdn.mdn.data import Normalisation
    from tdcr_mdn.mdn.fast import FastGMM

    torch.manual_seed(0)
    network = MixtureDensityNetwork(2, components, hidden=hidden, depth=3)
    with torch.no_grad():
        for parameter in network.parameters():
            parameter.add_(0.2 * torch.randn_like(parameter))
    model = TrainedModel(
        network,
        Normalisation(np.array(LIMITS), np.array([0.0, 0.01, 0.1]), np.array([0.03, 0.02, 0.05])),
        TrainSettings.from_config(schema_section("train", hidden=hidden, depth=3), 0, components),
        {},
    )
    fast = FastGMM(model)
    for d in np.random.default_rng(1).uniform(-0.01, 0.04, (5, 2)):
        mixture, reference = fast.mixture(d), model.gmm(d)
        np.testing.assert_allclose(mixture.weights, reference.weights, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(mixture.means, reference.means, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(
            mixture.precision_factors, reference.precision_factors, rtol=1e-4, atol=1e-3
        )
        np.testing.assert_allclose(
            mixture.covariances(), reference.covariances(), rtol=1e-4, atol=1e-12
        )
        # the raw pass under it: the same weights and means, as views of its own buffer
        weights, means, _ = fast(d)
        np.testing.assert_array_equal(weights, mixture.weights)
        np.testing.assert_array_equal(means, mixture.means)
    # the timing stage's floor calls read the weights and leave the last results alone
    kept = [part.copy() for part in fast(d)]
    fast.floor_call(d)
    fast.dispatch_call(d)
    for part, before in zip((fast.weights, fast.means, fast.precision), kept, strict=True):
        np.testing.assert_array_equal(part, before)
    with pytest.raises(TdcrError, match="takes 2 displacements, got 3"):
        fast(np.zeros(3))
    # other input types are converted, not compiled for: a list, float32, a strided view
    d = np.array([[0.01, 0.0], [0.02, 0.0]])
    expected = fast(d[:, 0].copy())[1].copy()
    for other in (d[:, 0], d[:, 0].astype(np.float32), [0.01, 0.02]):
        np.testing.assert_allclose(fast(other)[1], expected, rtol=1e-6)


def test_the_compiled_silu_matches_the_closed_form_over_the_float32_range():
    from tdcr_mdn.mdn.fast import _silu

    z = np.concatenate([np.linspace(-200, 200, 40001), [-87.5, -1e-3, 0.0, 1e-30, 88.7]])
    z = z.astype(np.float32)
    got = z.copy()
    _silu(got, np.empty_like(z), np.empty_like(z))
    exact = z.astype(np.float64) / (1.0 + np.exp(-z.astype(np.float64)))
    # a few float32 ulps; magnitudes below 1e-20 flushed to zero (no subnormal products)
    np.testing.assert_allclose(got, exact, rtol=3e-7, atol=1e-20)
    assert np.all(got[np.abs(exact) < 1e-20] == 0)
    assert np.all(np.isfinite(got))
