"""The mixture density network: the loss against references, recovery of known distributions,
model folders, mode collapse, the choice of K, and the train / evaluate / gmm commands."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import run_cli, schema_section, untrained_model, write_synthetic
from scipy.stats import multivariate_normal

from tdcr_mdn.errors import TdcrError
from tdcr_mdn.mdn.data import load_split, robot_limits
from tdcr_mdn.mdn.gmm import GaussianMixture
from tdcr_mdn.mdn.model import (
    EQ7_OFFSET_NATS,
    MixtureDensityNetwork,
    cholesky_factor,
    covariances,
    eq7_loss,
    mixture_log_density,
)
from tdcr_mdn.mdn.settings import TrainSettings
from tdcr_mdn.mdn.sweep import choose_model, expand_sweep
from tdcr_mdn.mdn.train import dataset_nll, train, weight_statistics
from tdcr_mdn.mdn.trained import TrainedModel, load_model, save_model
from tdcr_mdn.schema import load_schema, validate

LIMITS = [[-0.01, 0.04], [-0.01, 0.04]]
# the schema's mode-collapse rule: the weight threshold and the duplicates' overlap
COLLAPSE_RULE = tuple(
    schema_section("train")[k] for k in ("collapse_threshold", "duplicate_overlap")
)


def test_the_loss_is_the_mixture_log_density_of_torch_distributions():
    torch.manual_seed(0)
    b, p, k = 3, 50, 4
    points = torch.randn(b, p, 3, dtype=torch.float64)
    log_w = torch.log_softmax(torch.randn(b, k, dtype=torch.float64), -1)
    means = torch.randn(b, k, 3, dtype=torch.float64)
    u = 0.5 * torch.randn(b, k, 6, dtype=torch.float64)
    ours = mixture_log_density(points, log_w, means, u)
    ubar = cholesky_factor(u)
    mixture = torch.distributions.MixtureSameFamily(
        torch.distributions.Categorical(logits=log_w),
        torch.distributions.MultivariateNormal(
            means, precision_matrix=ubar.transpose(-1, -2) @ ubar
        ),
    )
    reference = mixture.log_prob(points.transpose(0, 1)).transpose(0, 1)
    torch.testing.assert_close(ours, reference, rtol=1e-10, atol=1e-10)
    # and one component against scipy, through the covariance
    cov = covariances(u)[0, 0].numpy()
    scipy_logpdf = multivariate_normal(means[0, 0].numpy(), cov).logpdf(points[0].numpy())
    single = mixture_log_density(
        points[:1], torch.zeros(1, 1, dtype=torch.float64), means[:1, :1], u[:1, :1]
    )
    np.testing.assert_allclose(single[0].numpy(), scipy_logpdf, rtol=1e-10)


def random_mixture(rng: np.random.Generator, k: int = 3) -> tuple[GaussianMixture, np.ndarray]:
    """A mixture of K correlated Gaussians a few millimetres wide (m), and its covariances."""
    weights = rng.dirichlet(np.ones(k))
    means = rng.normal(0.0, 0.02, (k, 3)) + np.array([0.0, 0.0, 0.1])
    a = rng.normal(0.0, 0.004, (k, 3, 3))
    covs = a @ a.transpose(0, 2, 1) + 1e-6 * np.eye(3)
    return GaussianMixture.from_covariances(weights, means, covs), covs


def test_the_mixture_log_density_is_the_closed_form_mixture_of_normals():
    rng = np.random.default_rng(0)
    gmm, covs = random_mixture(rng)
    points = gmm.means[rng.integers(0, 3, 300)] + rng.normal(0.0, 0.005, (300, 3))
    density = sum(
        w * multivariate_normal(m, c).pdf(points)
        for w, m, c in zip(gmm.weights, gmm.means, covs, strict=True)
    )
    np.testing.assert_allclose(gmm.log_density(points), np.log(density), rtol=1e-10)
    # the factors are upper triangular with Sigma^-1 = U^T U; from them alone, the same
    u = gmm.precision_factors
    np.testing.assert_array_equal(np.tril(u, -1), 0.0)
    np.testing.assert_allclose(np.linalg.inv(u.transpose(0, 2, 1) @ u), covs, rtol=1e-9)
    bare = GaussianMixture(gmm.weights, gmm.means, u)
    np.testing.assert_allclose(bare.covariances(), covs, rtol=1e-9)
    np.testing.assert_allclose(bare.log_density(points), gmm.log_density(points), rtol=1e-12)
    # a component of weight 0 adds nothing
    padded = GaussianMixture.from_covariances(
        np.append(gmm.weights, 0.0), np.vstack([gmm.means, [0, 0, 0]]), np.vstack([covs, covs[:1]])
    )
    np.testing.assert_allclose(padded.log_density(points), gmm.log_density(points), rtol=1e-12)


def test_samples_of_the_mixture_have_its_mean_and_covariance():
    gmm, covs = random_mixture(np.random.default_rng(1))
    n = 400_000
    drawn = gmm.sample(n, np.random.default_rng(2))
    assert drawn.shape == (n, 3)
    mean = gmm.weights @ gmm.means
    spread = gmm.means - mean
    cov = np.einsum("k,kij->ij", gmm.weights, covs + spread[:, :, None] * spread[:, None, :])
    sd = np.sqrt(np.diag(cov))
    np.testing.assert_allclose(drawn.mean(axis=0), mean, atol=float(5 * sd.max() / np.sqrt(n)))
    # the sample covariance's error is about sd_i sd_j sqrt(2 / n) (a little more: the tails)
    np.testing.assert_allclose(np.cov(drawn.T), cov, atol=float(10 * sd.max() ** 2 / np.sqrt(n)))


def test_the_mixture_json_round_trips_and_a_wrong_field_is_named(tmp_path):
    gmm, _ = random_mixture(np.random.default_rng(3))
    path = tmp_path / "gmm.json"
    path.write_text(json.dumps(gmm.to_json(), indent=1))
    again = GaussianMixture.read_json(path)
    assert again.to_json() == gmm.to_json()  # the covariances as written, to the bit
    np.testing.assert_allclose(again.precision_factors, gmm.precision_factors, rtol=1e-12)
    good = gmm.to_json()
    for data, message in [
        ([1.0], "g.json: expected an object with weights, means, covariances"),
        ({"weights": [1.0]}, "g.json: missing means, covariances"),
        ({**good, "means": good["means"][:2]}, r"g.json: expected weights \(K,\), means"),
        ({**good, "weights": [0.5, 0.5, 0.5]}, "g.json: weights must be >= 0 and sum to 1"),
        ({**good, "covariances": [(-np.eye(3)).tolist()] * 3}, r"g.json: covariances\[0\] is not"),
        ({**good, "means": [["a", 0, 0]] * 3}, "g.json: weights, means and covariances must be"),
    ]:
        with pytest.raises(TdcrError, match=message):
            GaussianMixture.from_json(data, "g.json")
    with pytest.raises(TdcrError, match="no such file"):
        GaussianMixture.read_json(tmp_path / "none.json")


def test_the_gmm_command_prints_the_networks_mixture_in_metres(tmp_path, capsys):
    """Its JSON, byte for byte: weights, means and covariances of the float32 network's
    outputs taken to float64, Sigma = (U^T U)^-1 in the normalised frame scaled to metres."""
    from tdcr_mdn.cli import main

    model = untrained_model(LIMITS, 3, perturb=0.3, scale=(0.03, 0.02, 0.05))
    save_model(model, tmp_path / "model")
    d = np.array([0.01, -0.005])
    assert main(["gmm", "--model", str(tmp_path / "model"), "--displacements", "0.01,-0.005"]) == 0
    with torch.no_grad():
        inputs = torch.as_tensor(model.normalisation.inputs(d[None]), dtype=torch.float32)
        log_w, means, u = model.network(inputs)
    scale = torch.as_tensor(model.normalisation.scale)
    centre = torch.as_tensor(model.normalisation.centre)
    expected = {
        "weights": log_w.double().exp()[0].tolist(),
        "means": (means.double() * scale + centre)[0].tolist(),
        "covariances": (covariances(u.double()) * scale[:, None] * scale[None, :])[0].tolist(),
    }
    assert capsys.readouterr().out == json.dumps(expected, indent=1) + "\n"
    g = model.gmm(d)
    assert g.to_json() == expected
    # the same density as the model's own (float32 torch) pass
    points = g.means[0] + np.random.default_rng(0).normal(0.0, 0.01, (50, 3))
    reference = model.log_density(d[None], points[None])[0]
    np.testing.assert_allclose(g.log_density(points), reference, rtol=1e-5, atol=1e-3)
    u_m = g.precision_factors
    np.testing.assert_allclose(
        np.linalg.inv(u_m.transpose(0, 2, 1) @ u_m), g.covariances(), rtol=1e-9
    )


def test_k1_matches_the_closed_form_gaussian_fit(tmp_path):
    mean = np.array([0.02, -0.01, 0.12])
    cov = np.array([[4e-5, 1e-5, 0.0], [1e-5, 2e-5, 5e-6], [0.0, 5e-6, 9e-5]])

    def sampler(d, n, rng):
        return rng.multivariate_normal(mean, cov, n)

    d = np.random.default_rng(1).uniform(-0.01, 0.04, (24, 2))
    write_synthetic(tmp_path / "ds", d, sampler, 400)
    data, metadata = load_split(tmp_path / "ds", "train")
    model = train(
        data,
        robot_limits(metadata),
        TrainSettings.from_config(
            schema_section(
                "train",
                hidden=16,
                depth=1,
                learning_rate=0.01,
                points_per_configuration=200,
                batch_configurations=16,
                epochs=300,
                patience=300,
                validation_fraction=0.2,
            ),
            0,
            1,
        ),
    )
    xyz = data.points.astype(np.float64)
    fit_mean, fit_cov = xyz.mean(axis=0), np.cov(xyz.T, bias=True)
    closed_form_nll = -multivariate_normal(fit_mean, fit_cov).logpdf(xyz).mean()
    nll, n = dataset_nll(model, data)
    assert n == len(xyz)
    assert nll == pytest.approx(closed_form_nll, abs=0.03)
    for g in model.mixtures(d[:3]):
        np.testing.assert_allclose(g.weights, 1.0)
        np.testing.assert_allclose(g.means[0], fit_mean, atol=3e-4)
        np.testing.assert_allclose(g.covariances()[0], fit_cov, atol=1.5e-5)


def known_gmm(d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A conditional GMM: two components whose means move with d (m)."""
    shift = np.array([2.0 * d[0], -1.5 * d[1], d[0] + d[1]])
    means = np.array([[0.0, 0.0, 0.10], [0.03, 0.01, 0.14]]) + shift
    covs = np.array([np.diag([2e-5, 1e-5, 3e-5]), np.diag([1e-5, 3e-5, 1e-5])])
    return np.array([0.35, 0.65]), means, covs


def sample_known(d, n, rng):
    w, means, covs = known_gmm(d)
    pick = rng.choice(2, size=n, p=w)
    return np.array([rng.multivariate_normal(means[k], covs[k]) for k in pick])


def true_nll(data) -> float:
    total, n = 0.0, 0
    for c in range(len(data)):
        w, means, covs = known_gmm(data.displacements[c])
        xyz = data.points[data.start[c] : data.start[c] + data.count[c]].astype(np.float64)
        dens = sum(w[k] * multivariate_normal(means[k], covs[k]).pdf(xyz) for k in range(2))
        total -= np.log(dens).sum()
        n += len(xyz)
    return total / n


def test_a_known_conditional_gmm_is_learned_to_its_true_nll(tmp_path):
    d = np.random.default_rng(2).uniform(-0.01, 0.04, (64, 2))
    write_synthetic(tmp_path / "ds", d, sample_known, 300)
    data, metadata = load_split(tmp_path / "ds", "train")
    test, _ = load_split(tmp_path / "ds", "test")
    model = train(
        data,
        robot_limits(metadata),
        TrainSettings.from_config(
            schema_section(
                "train",
                hidden=64,
                depth=2,
                learning_rate=0.005,
                points_per_configuration=128,
                batch_configurations=16,
                epochs=150,
                patience=40,
            ),
            3,
            2,
        ),
    )
    nll, _ = dataset_nll(model, test)
    assert nll == pytest.approx(true_nll(test), abs=0.15)
    assert nll > true_nll(test) - 0.05  # cannot beat the truth by more than sampling noise
    weights = np.mean([np.sort(g.weights) for g in model.mixtures(test.displacements)], axis=0)
    np.testing.assert_allclose(weights, [0.35, 0.65], atol=0.08)


def test_save_and_load_give_identical_outputs(tmp_path):
    d = np.random.default_rng(3).uniform(-0.01, 0.04, (12, 2))
    write_synthetic(tmp_path / "ds", d, sample_known, 50)
    data, metadata = load_split(tmp_path / "ds", "train")
    model = train(
        data,
        robot_limits(metadata),
        TrainSettings.from_config(
            schema_section(
                "train",
                hidden=8,
                depth=1,
                epochs=2,
                points_per_configuration=8,
                validation_fraction=0.3,
            ),
            0,
            3,
        ),
    )
    save_model(model, tmp_path / "model")
    again = load_model(tmp_path / "model")
    for ours, theirs in zip(model.mixtures(d), again.mixtures(d), strict=True):
        assert ours.to_json() == theirs.to_json()
        np.testing.assert_array_equal(ours.precision_factors, theirs.precision_factors)
    test, _ = load_split(tmp_path / "ds", "test")
    assert dataset_nll(model, test) == dataset_nll(again, test)
    assert again.settings.learning_rate_schedule == "cosine"
    # a folder from before the schedule was a setting was trained at a constant step size
    meta = json.loads((tmp_path / "model" / "model.json").read_text())
    del meta["settings"]["learning_rate_schedule"]
    (tmp_path / "model" / "model.json").write_text(json.dumps(meta))
    assert load_model(tmp_path / "model").settings.learning_rate_schedule == "constant"


def _scheduled_rates(schedule: str, learning_rate: float, total_steps: int) -> list[float]:
    """The step size of every optimiser step under the training's scheduler."""
    from tdcr_mdn.mdn.train import learning_rate_scheduler

    optimiser = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=learning_rate)
    scheduler = learning_rate_scheduler(optimiser, schedule, total_steps)
    rates = []
    for _ in range(total_steps):
        optimiser.step()
        rates.append(optimiser.param_groups[0]["lr"])
        scheduler.step()
    return rates


def test_the_cosine_schedule_falls_from_the_learning_rate_to_a_hundredth(tmp_path):
    # the closed form the schedule was written as before torch's CosineAnnealingLR gave it
    def closed_form(step: int, total_steps: int) -> float:
        progress = min(1.0, step / max(1, total_steps - 1))
        return 0.01 + 0.99 * 0.5 * (1.0 + np.cos(np.pi * progress))

    for total_steps in (1, 2, 3, 101, 9750):  # 9750: the paper-scale run's 150 epochs x 65
        rates = _scheduled_rates("cosine", 3e-3, total_steps)
        expected = [3e-3 * closed_form(step, total_steps) for step in range(total_steps)]
        np.testing.assert_allclose(rates, expected, rtol=1e-13, atol=0)
    factors = [r / 3e-3 for r in _scheduled_rates("cosine", 3e-3, 101)]
    assert factors[0] == 1.0 and factors[-1] == pytest.approx(0.01)
    assert factors[50] == pytest.approx((1.0 + 0.01) / 2)  # half-way down the cosine
    assert factors[25] == pytest.approx(0.01 + 0.99 * (1 + np.cos(np.pi / 4)) / 2)
    assert np.all(np.diff(factors) < 0)
    assert set(_scheduled_rates("constant", 3e-3, 101)) == {3e-3}
    with pytest.raises(TdcrError, match="learning_rate_schedule: 'linear' is not one of"):
        TrainSettings.from_config(schema_section("train", learning_rate_schedule="linear"), 0, 5)

    # and training follows it: the last step of the last epoch runs at a hundredth
    d = np.random.default_rng(3).uniform(-0.01, 0.04, (12, 2))
    write_synthetic(tmp_path / "ds", d, sample_known, 50)
    data, metadata = load_split(tmp_path / "ds", "train")
    for schedule, last in (("cosine", 0.01), ("constant", 1.0)):
        settings = TrainSettings.from_config(
            schema_section(
                "train",
                hidden=8,
                depth=1,
                epochs=4,
                patience=10,
                points_per_configuration=8,
                batch_configurations=4,
                learning_rate=0.002,
                learning_rate_schedule=schedule,
            ),
            0,
            1,
        )
        rates = train(data, robot_limits(metadata), settings).history["learning_rate"]
        assert len(rates) == 4 and rates[-1] == pytest.approx(0.002 * last)
        assert rates == sorted(rates, reverse=True)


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


def test_the_eq7_loss_is_the_exact_nll_without_the_gaussian_constant():
    assert EQ7_OFFSET_NATS == pytest.approx(2.756815599614018)
    assert eq7_loss(-8.9) == pytest.approx(-11.6568, abs=1e-4)
    np.testing.assert_allclose(eq7_loss(np.array([0.0, -1.0])), [-2.7568, -3.7568], atol=1e-4)
    # Eq. 7 written out: -log sum_i w_i exp(sum_j diag(U_i)_j - ||Ubar_i (x - mu_i)||^2 / 2)
    torch.manual_seed(2)
    points = torch.randn(2, 30, 3, dtype=torch.float64)
    log_w = torch.log_softmax(torch.randn(2, 3, dtype=torch.float64), -1)
    means = torch.randn(2, 3, 3, dtype=torch.float64)
    u = 0.3 * torch.randn(2, 3, 6, dtype=torch.float64)
    ubar = cholesky_factor(u)
    r = torch.einsum("bkij,bpkj->bpki", ubar, points[:, :, None, :] - means[:, None])
    inside = u[..., :3].sum(-1)[:, None] - 0.5 * (r**2).sum(-1)
    paper = -torch.logsumexp(log_w[:, None] + inside, -1).mean()
    exact = -mixture_log_density(points, log_w, means, u).mean()
    assert float(paper) == pytest.approx(eq7_loss(float(exact)), abs=1e-12)


def test_seeds_are_distinct_reproducible_and_share_the_validation_split(tmp_path):
    from tdcr_mdn.mdn.sweep import model_seeds
    from tdcr_mdn.mdn.train import split_training

    assert model_seeds(0, 3) == [0, 1, 2] and model_seeds(7, 2) == [7, 8]
    assert len(set(model_seeds(5, 10))) == 10 and model_seeds(5, 10) == model_seeds(5, 10)
    with pytest.raises(TdcrError, match=r"train\.seeds: 0 must be"):
        model_seeds(0, 0)
    d = np.random.default_rng(5).uniform(-0.01, 0.04, (16, 2))
    write_synthetic(tmp_path / "ds", d, sample_known, 30)
    data, metadata = load_split(tmp_path / "ds", "train")

    def settings(seed, validation_seed=0):
        return TrainSettings.from_config(
            schema_section(
                "train",
                hidden=8,
                depth=1,
                epochs=2,
                points_per_configuration=8,
                validation_fraction=0.25,
            ),
            seed,
            2,
            validation_seed,
        )

    held = [split_training(data, settings(s))[1].config_ids for s in (0, 1, 2)]
    assert all(np.array_equal(held[0], h) for h in held)
    # without a validation seed the split follows the seed, as model folders before had it
    assert not np.array_equal(
        split_training(data, settings(1, None))[1].config_ids,
        split_training(data, settings(2, None))[1].config_ids,
    )
    limits = robot_limits(metadata)
    one, again, other = (train(data, limits, settings(s)) for s in (1, 1, 2))
    for ours, theirs in zip(one.mixtures(d), again.mixtures(d), strict=True):
        np.testing.assert_array_equal(ours.weights, theirs.weights)
        np.testing.assert_array_equal(ours.means, theirs.means)
    means = [np.stack([g.means for g in m.mixtures(d)]) for m in (one, other)]
    assert not np.allclose(*means)
    with pytest.raises(TdcrError, match="validation_seed: -1"):
        TrainSettings.from_config(schema_section("train"), 0, 5, -1)


def test_bad_input_gives_clear_errors(tmp_path):
    with pytest.raises(TdcrError, match="components: 0 must be >= 1"):
        TrainSettings.from_config(schema_section("train"), 0, 0)
    with pytest.raises(TdcrError, match="not found"):
        load_split(tmp_path / "nothing", "train")
    d = np.random.default_rng(4).uniform(-0.01, 0.04, (8, 2))
    write_synthetic(tmp_path / "ds", d, sample_known, 10)
    with pytest.raises(TdcrError, match="no configuration in split 'validation'"):
        load_split(tmp_path / "ds", "validation")
    meta = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    (tmp_path / "ds" / "dataset.json").write_text(json.dumps({**meta, "n_tendons": 3}))
    with pytest.raises(TdcrError, match="lacks"):
        load_split(tmp_path / "ds", "train")
    with pytest.raises(TdcrError, match="not a model folder"):
        load_model(tmp_path)


def test_train_evaluate_and_gmm_commands(tmp_path):
    d = np.random.default_rng(5).uniform(-0.01, 0.04, (16, 2))
    write_synthetic(tmp_path / "ds", d, sample_known, 60)
    trained = run_cli(
        "train",
        "--dataset",
        str(tmp_path / "ds"),
        "--components",
        "2",
        "--out",
        str(tmp_path / "model"),
        "--epochs",
        "3",
        "--seed",
        "1",
        "--hidden",
        "16",
    )
    assert trained.returncode == 0, trained.stderr
    summary = json.loads(trained.stdout)
    assert summary["components"] == 2 and (tmp_path / "model" / "model.pt").is_file()
    # the flags given win; every other setting is the pipeline's default, the schema's
    schema = load_schema(Path(__file__).parents[1] / "workflow/schemas/config.schema.yaml")
    defaults = validate({}, schema, "the schema")["train"]
    settings = load_model(tmp_path / "model").settings
    assert (settings.epochs, settings.hidden, settings.seed) == (3, 16, 1)
    for name in ("patience", "depth", "learning_rate", "points_per_configuration"):
        assert getattr(settings, name) == defaults[name], name
    evaluated = run_cli(
        "evaluate", "--model", str(tmp_path / "model"), "--dataset", str(tmp_path / "ds")
    )
    assert evaluated.returncode == 0, evaluated.stderr
    out = json.loads(evaluated.stdout)
    test, _ = load_split(tmp_path / "ds", "test")
    assert out["configurations"] == len(test) and out["points"] == len(test.points)
    assert out["nll"] == pytest.approx(dataset_nll(load_model(tmp_path / "model"), test)[0])
    gmm = run_cli("gmm", "--model", str(tmp_path / "model"), "--displacements", "0.01,-0.005")
    assert gmm.returncode == 0, gmm.stderr
    g = json.loads(gmm.stdout)
    assert np.shape(g["means"]) == (2, 3) and np.shape(g["covariances"]) == (2, 3, 3)
    assert sum(g["weights"]) == pytest.approx(1.0)
    wrong = run_cli("gmm", "--model", str(tmp_path / "model"), "--displacements", "0.01")
    assert wrong.returncode == 2 and "takes 2 displacements, got 1" in wrong.stderr
    bad_k = run_cli(
        "train",
        "--dataset",
        str(tmp_path / "ds"),
        "--components",
        "0",
        "--out",
        str(tmp_path / "m0"),
    )
    assert bad_k.returncode == 2 and "components: 0 must be >= 1" in bad_k.stderr
    assert not (tmp_path / "m0").exists()


# (32, 4): every layer a whole number of the kernel's blocks of four rows; (30, 3): none is,
# so the padding rows and columns are exercised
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
