"""Mode collapse (light and duplicated components, the Bhattacharyya overlap), the choice of K
over a sweep, and the sweep's combinations."""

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
from tdcr_mdn.mdn.sweep import choose_model, expand_sweep
from tdcr_mdn.mdn.train import weight_statistics
from tdcr_mdn.mdn.trained import TrainedModel

LIMITS = [[-0.01, 0.04], [-0.01, 0.04]]
# the schema's mode-collapse rule: the weight threshold and the duplicates' overlap
COLLAPSE_RULE = tuple(
    schema_section("train")[k] for k in ("collapse_threshold", "duplicate_overlap")
)


def _fixed_model(means_bias: list[float], logits_bias: list[float]):
    """A model with the same mixture at every configuration: unit Gaussians (normalised
    frame) at the given means (K x 3, flattened), weights softmax(logits)."""
    from tdcr_mdn.mdn.data import Normalisation

    k = len(logits_bias)
    network = MixtureDensityNetwork(2, k, hidden=4, depth=1)
    with torch.no_grad():
        network.means.weight.zero_()
        network.means.bias.copy_(torch.tensor(means_bias))
        network.logits.bias.copy_(torch.tensor(logits_bias))
    return TrainedModel(
        network,
        Normalisation(np.array(LIMITS), np.zeros(3), np.ones(3)),
        TrainSettings.from_config(schema_section("train"), 0, k),
        {},
    )


def test_collapse_is_a_light_or_a_duplicated_component():
    configurations = np.random.default_rng(0).uniform(-0.01, 0.04, (20, 2))
    apart = [0.0, 0, 0, 3, 0, 0, 0, 3, 0]
    light = weight_statistics(
        _fixed_model(apart, [0.0, 0.0, -12.0]), configurations, *COLLAPSE_RULE
    )
    assert light["collapsed"] == 1 and light["collapsed_components"] == [2]
    assert light["low_weight_components"] == [2] and light["duplicate_pairs"] == []
    assert light["weight_mean"][2] < 1e-4
    # components 0 and 1 are one Gaussian whose weight is split: the model needed one fewer
    twins = weight_statistics(
        _fixed_model([0.0, 0, 0, 0.1, 0, 0, 0, 3, 0], [0.0, 0.0, 0.0]),
        configurations,
        *COLLAPSE_RULE,
    )
    assert twins["duplicate_pairs"] == [[0, 1]] and twins["collapsed_components"] == [1]
    assert twins["low_weight_components"] == [] and twins["max_overlap"] > 0.99
    # a component heavy at a few configurations only is not collapsed if its mean is above
    clean = weight_statistics(_fixed_model(apart, [0.0, 0.0, 0.0]), configurations, *COLLAPSE_RULE)
    assert clean["collapsed"] == 0 and clean["max_overlap"] < 0.5


def test_the_bhattacharyya_coefficient_is_one_for_one_gaussian_and_falls_with_distance():
    from tdcr_mdn.mdn.train import bhattacharyya_coefficient

    cov = np.stack([np.eye(3), np.eye(3), 4 * np.eye(3)])[None]
    means = np.array([[[0.0, 0, 0], [1.0, 0, 0], [0.0, 0, 0]]])
    assert bhattacharyya_coefficient(means, cov, 0, 0)[0] == pytest.approx(1.0)
    assert bhattacharyya_coefficient(means, cov, 0, 1)[0] == pytest.approx(np.exp(-1 / 8))
    # equal means, the spread doubled: (3/2) ln(((1 + 4) / 2) / 2)
    assert bhattacharyya_coefficient(means, cov, 0, 2)[0] == pytest.approx(
        np.exp(-1.5 * np.log(1.25))
    )


def _sweep(nll: dict[int, list[float]], collapsed: dict[tuple[int, int], object] = ()):
    """Results of a synthetic sweep: K -> validation NLL per seed; the test NLL is made best
    for the largest K, so that a choice on test would differ."""
    collapsed = dict(collapsed)
    largest = max(nll)
    return [
        {
            "combination": "default",
            "components": k,
            "seed": seed,
            "val_nll": v,
            "test_nll": v - (1.0 if k == largest else 0.0),
            "collapse": collapsed.get((k, seed), {"collapsed": 0}),
        }
        for k, values in nll.items()
        for seed, v in enumerate(values)
    ]


def test_the_choice_is_the_smallest_k_within_the_tolerance_of_the_best_on_validation():
    nll = {
        1: [-7.0, -7.1, -7.05],
        3: [-8.40, -8.44, -8.42],  # mean -8.42: 0.08 above the best, outside
        4: [-8.46, -8.48, -8.44],  # mean -8.46: inside 0.05 of -8.50
        5: [-8.50, -8.49, -8.51],  # the best mean
        6: [-8.49, -8.50, -8.51],
    }
    chosen = choose_model(_sweep(nll), tolerance=0.05)
    assert (chosen["components"], chosen["seed"]) == (4, 1)  # K 4's best seed, -8.48
    assert chosen["selected_by"] == "validation" and chosen["best_components"] == 5
    assert chosen["val_nll"] == -8.48 and chosen["test_nll"] == -8.48
    assert chosen["test_loss_eq7"] == pytest.approx(-8.48 - 1.5 * np.log(2 * np.pi))
    assert "0.05 nats per point" in chosen["rule"] and "K = 4" in chosen["reason"]
    row = next(r for r in chosen["per_k"] if r["components"] == 4)
    assert row["seeds"] == [0, 1, 2] and row["collapsed_seeds"] == []
    assert row["val_nll_mean"] == pytest.approx(-8.46)
    assert row["val_nll_std"] == pytest.approx(np.std([-8.46, -8.48, -8.44], ddof=1))
    assert row["test_nll_mean"] == pytest.approx(-8.46) and row["test_nll_std"] > 0
    assert row["test_loss_eq7_mean"] == pytest.approx(-8.46 - 2.7568, abs=1e-4)
    assert [r["within_tolerance"] for r in chosen["per_k"]] == [False, False, True, True, True]
    # no tolerance: the best mean itself; a wide one: the smallest K
    assert choose_model(_sweep(nll), tolerance=0.0)["components"] == 5
    assert choose_model(_sweep(nll), tolerance=2.0)["components"] == 1


def test_the_choice_rejects_collapsed_and_duplicated_models():
    nll = {3: [-8.30, -8.30], 4: [-8.46, -8.47], 5: [-8.50, -8.50], 6: [-8.60, -8.61]}
    apart = [0.0, 0, 0, 3, 0, 0, 0, 3, 0]
    configurations = np.random.default_rng(1).uniform(-0.01, 0.04, (10, 2))
    light = weight_statistics(
        _fixed_model(apart, [0.0, 0.0, -12.0]), configurations, *COLLAPSE_RULE
    )
    twins = weight_statistics(
        _fixed_model([0.0, 0, 0, 0, 0, 0, 0, 3, 0], [0.0, 0.0, 0.0]), configurations, *COLLAPSE_RULE
    )
    # K = 6 is the best but collapsed in one seed; K = 4 has a duplicated component
    results = _sweep(nll, {(6, 0): light, (4, 1): twins})
    chosen = choose_model(results, tolerance=0.05)
    assert chosen["components"] == 5 and chosen["best_components"] == 5
    rows = {r["components"]: r for r in chosen["per_k"]}
    assert rows[6]["collapsed_seeds"] == [0] and rows[4]["collapsed_seeds"] == [1]
    assert not rows[6]["eligible"] and not rows[4]["eligible"] and rows[5]["eligible"]
    assert chosen["collapsed_models"] == [
        {"combination": "default", "components": 4, "seed": 1},
        {"combination": "default", "components": 6, "seed": 0},
    ]
    assert "2 of 4 K without mode collapse" in chosen["reason"]
    # every K collapsed: the rule runs over all, and says so
    everything = _sweep({2: [-8.0], 3: [-8.2]}, {(2, 0): light, (3, 0): twins})
    fallback = choose_model(everything, tolerance=0.05)
    assert fallback["components"] == 3 and fallback["reason"].startswith("every K has")
    with pytest.raises(TdcrError, match="no trained model"):
        choose_model([], tolerance=0.05)


def test_the_sweep_expands_every_combination():
    assert set(expand_sweep({"hidden": [8, 16], "learning_rate": [0.1, 0.2], "depth": 2})) == {
        "hidden-8_learning_rate-0.1",
        "hidden-8_learning_rate-0.2",
        "hidden-16_learning_rate-0.1",
        "hidden-16_learning_rate-0.2",
    }
    # the seeds are the sweep's own axis, never a swept setting
    assert expand_sweep({"seed": [1, 2], "validation_seed": 3, "seeds": 2}) == {"default": {}}
