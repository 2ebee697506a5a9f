"""Training and evaluation of the mixture density network.

Training minimises the mean NLL per point with Adam over minibatches of configurations, a fixed
number of points sampled from each configuration's cloud; by default the step size decays
along a cosine from ``learning_rate`` to a hundredth of it over the epochs. A validation split
carved from the training configurations (never the test set) decides early stopping, and the
best epoch's weights are kept. The model's ``seed`` feeds its initialisation and batching, the
``validation_seed`` the validation split, so that the seeds of a sweep share one validation set
and their validation NLLs compare. Every NLL reported is the exact one, in nats per point with
points in metres (the paper's Eq. 7 convention: :func:`tdcr_mdn.mdn.model.eq7_loss`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from tdcr_mdn.errors import TdcrError
from tdcr_mdn.mdn.data import (
    ConfigurationPoints,
    fit_normalisation,
    validation_split,
)
from tdcr_mdn.mdn.model import MixtureDensityNetwork, mixture_log_density
from tdcr_mdn.mdn.settings import TrainSettings
from tdcr_mdn.mdn.trained import TrainedModel

FINAL_LEARNING_RATE_FRACTION = 0.01  # where the cosine ends, relative to learning_rate


def learning_rate_scheduler(
    optimiser: torch.optim.Optimizer, schedule: str, total_steps: int
) -> torch.optim.lr_scheduler.LRScheduler:
    """The step size of each of the ``total_steps`` optimiser steps (``step()`` after each),
    from the optimiser's ``learning_rate``: that throughout for "constant"; for "cosine", that at
    the first step falling along half a cosine to FINAL_LEARNING_RATE_FRACTION of it at the last:
    torch's CosineAnnealingLR with T_max the last step's index, which gives the closed form
    low + (1 - low) (1 + cos(pi step / (total_steps - 1))) / 2 to 1e-13 (tests/test_mdn.py).
    Small steps at the end settle the weights in the minimum that large ones keep jumping
    around; on the paper-scale data this halved the IK's tip error against a constant step size
    (docs/design.md)."""
    if schedule == "constant":
        return torch.optim.lr_scheduler.LambdaLR(optimiser, lambda _: 1.0)
    (base,) = {group["lr"] for group in optimiser.param_groups}
    return torch.optim.lr_scheduler.CosineAnnealingLR(
        optimiser, T_max=max(1, total_steps - 1), eta_min=FINAL_LEARNING_RATE_FRACTION * base
    )


def _batch_nll(network, inputs, points, log_jacobian) -> torch.Tensor:
    log_w, means, u = network(inputs)
    return -(mixture_log_density(points, log_w, means, u).mean()) + log_jacobian


def dataset_nll(
    model: TrainedModel, data: ConfigurationPoints, chunk: int = 200_000
) -> tuple[float, int]:
    """Mean NLL per point (nats, metres) over every point of every configuration, and the
    number of points."""
    model.network.eval()
    total, n = 0.0, 0
    inputs = torch.as_tensor(model.normalisation.inputs(data.displacements), dtype=torch.float32)
    with torch.no_grad():
        log_w, means, u = model.network(inputs)
        for c in range(len(data)):
            start, count = int(data.start[c]), int(data.count[c])
            for offset in range(0, count, chunk):
                block = data.points[start + offset : start + min(count, offset + chunk)]
                p = torch.as_tensor(model.normalisation.points(block), dtype=torch.float32)
                logp = mixture_log_density(
                    p[None], log_w[c : c + 1], means[c : c + 1], u[c : c + 1]
                )
                total += float(logp.double().sum())
                n += len(block)
    return -total / n + model.normalisation.log_jacobian, n


def split_training(
    data: ConfigurationPoints, settings: TrainSettings
) -> tuple[ConfigurationPoints, ConfigurationPoints]:
    """(training, validation) configurations of the train split, as :func:`train` uses them."""
    train_rows, val_rows = validation_split(
        len(data), settings.validation_fraction, settings.split_seed
    )
    return data.subset(train_rows), data.subset(val_rows)


def train(
    data: ConfigurationPoints,
    limits: np.ndarray,
    settings: TrainSettings,
    on_epoch: Callable[[int, float, float], None] | None = None,
    log: logging.Logger | None = None,
    threads: int = 1,
) -> TrainedModel:
    """Train on the configurations of ``data`` (the dataset's train split)."""
    log = log or logging.getLogger(__name__)
    torch.manual_seed(settings.seed)
    torch.set_num_threads(max(1, threads))
    rng = np.random.default_rng([settings.seed, 0x7A1])
    training, validation = split_training(data, settings)
    normalisation = fit_normalisation(training, limits)
    network = MixtureDensityNetwork(
        normalisation.limits.shape[0], settings.components, settings.hidden, settings.depth
    )
    optimiser = torch.optim.Adam(network.parameters(), lr=settings.learning_rate)
    model = TrainedModel(network, normalisation, settings, {})
    train_inputs = torch.as_tensor(
        normalisation.inputs(training.displacements), dtype=torch.float32
    )
    # a fixed validation sample, so that epochs are compared on the same points
    val_inputs = torch.as_tensor(
        normalisation.inputs(validation.displacements), dtype=torch.float32
    )
    val_points = torch.as_tensor(
        normalisation.points(
            validation.sample(
                np.arange(len(validation)),
                settings.points_per_configuration,
                np.random.default_rng([settings.split_seed, 0x7A2]),
            )
        ),
        dtype=torch.float32,
    )
    jacobian = normalisation.log_jacobian
    history: dict[str, list[float]] = {
        "train_nll": [],
        "val_nll": [],
        "learning_rate": [],  # of the epoch's last step
        "epoch_seconds": [],
    }
    best = (np.inf, -1, None)
    steps_per_epoch = -(-len(training) // settings.batch_configurations)
    scheduler = learning_rate_scheduler(
        optimiser, settings.learning_rate_schedule, settings.epochs * steps_per_epoch
    )
    began = time.perf_counter()
    for epoch in range(settings.epochs):
        started = time.perf_counter()
        network.train()
        order = rng.permutation(len(training))
        losses, weights = [], []
        for first in range(0, len(order), settings.batch_configurations):
            rows = order[first : first + settings.batch_configurations]
            points = torch.as_tensor(
                normalisation.points(training.sample(rows, settings.points_per_configuration, rng)),
                dtype=torch.float32,
            )
            loss = _batch_nll(network, train_inputs[rows], points, jacobian)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            rate = optimiser.param_groups[0]["lr"]  # this step's; the scheduler sets the next
            scheduler.step()
            losses.append(float(loss.detach()))
            weights.append(len(rows))
        network.eval()
        with torch.no_grad():
            val = float(_batch_nll(network, val_inputs, val_points, jacobian))
        train_nll = float(np.average(losses, weights=weights))
        history["train_nll"].append(train_nll)
        history["val_nll"].append(val)
        history["learning_rate"].append(rate)
        history["epoch_seconds"].append(time.perf_counter() - started)
        if on_epoch is not None:
            on_epoch(epoch, train_nll, val)
        if not np.isfinite(train_nll):
            # the weights are no longer finite: no later epoch can recover
            log.warning("epoch %d: the training NLL is not finite; stopping", epoch)
            break
        if val < best[0]:
            best = (val, epoch, {k: v.clone() for k, v in network.state_dict().items()})
        if epoch % 10 == 0 or epoch == settings.epochs - 1:
            log.info(
                "K=%d epoch %d: train NLL %.4f, validation NLL %.4f (best %.4f at %d)",
                settings.components,
                epoch,
                train_nll,
                val,
                best[0],
                best[1],
            )
        if epoch - best[1] >= settings.patience:
            log.info(
                "early stop at epoch %d: no validation gain for %d epochs", epoch, settings.patience
            )
            break
    if best[2] is None:
        raise TdcrError(
            f"training diverged: no epoch gave a finite validation NLL "
            f"(learning_rate {settings.learning_rate} too large?)"
        )
    network.load_state_dict(best[2])
    history.update(
        best_epoch=best[1],
        best_val_nll=best[0],
        train_seconds=time.perf_counter() - began,
        train_configurations=len(training),
        val_configurations=len(validation),
    )
    model.history = history
    return model


def bhattacharyya_coefficient(
    means: np.ndarray, covariances: np.ndarray, i: int, j: int
) -> np.ndarray:
    """BC(N_i, N_j) = exp(-D_B) in (0, 1] per configuration, for means (B, K, 3) and
    covariances (B, K, 3, 3): 1 for identical Gaussians. D_B = (1/8) dmu^T S^-1 dmu +
    (1/2) ln(det S / sqrt(det S_i det S_j)) with S = (S_i + S_j) / 2: the first term is the
    mean's separation in units of their spread, the second the difference in shape and size."""
    ci, cj = covariances[:, i], covariances[:, j]
    pooled = 0.5 * (ci + cj)
    dmu = means[:, i] - means[:, j]
    maha = np.einsum("bi,bi->b", dmu, np.linalg.solve(pooled, dmu[..., None])[..., 0])
    logdet = np.linalg.slogdet(pooled)[1] - 0.5 * (
        np.linalg.slogdet(ci)[1] + np.linalg.slogdet(cj)[1]
    )
    return np.exp(-(maha / 8.0 + 0.5 * logdet))


def weight_statistics(
    model: TrainedModel,
    displacements: np.ndarray,
    threshold: float,
    duplicate_overlap: float,
) -> dict[str, Any]:
    """Mode collapse (Sec. 4) at the given configurations (the validation set's). Component k
    is collapsed when it carries almost no mass, its weight averaged over the configurations
    below ``threshold``; or when it duplicates a component j < k: the same place and shape
    (their Bhattacharyya coefficient, median over the configurations, at least
    ``duplicate_overlap``; 0.95 allows the means 0.64 standard deviations apart at equal
    covariances, or standard deviations 30% apart at equal means), the weight split between
    two copies of one Gaussian. Either way the model needed fewer components."""
    mixtures = model.mixtures(displacements)
    weights = np.stack([g.weights for g in mixtures])
    means = np.stack([g.means for g in mixtures])
    covariances = np.stack([g.covariances() for g in mixtures])
    mean_weight = weights.mean(axis=0)
    low = mean_weight < threshold
    k = weights.shape[1]
    duplicates, overlap = [], np.eye(k)
    for i in range(k):
        for j in range(i + 1, k):
            bc = float(np.median(bhattacharyya_coefficient(means, covariances, i, j)))
            overlap[i, j] = overlap[j, i] = bc
            if bc >= duplicate_overlap:
                duplicates.append([i, j])
    duplicated = np.zeros(k, bool)
    for _, j in duplicates:
        duplicated[j] = True
    collapsed = low | duplicated
    return {
        "threshold": threshold,
        "duplicate_overlap": duplicate_overlap,
        "collapsed": int(collapsed.sum()),
        "collapsed_components": np.flatnonzero(collapsed).tolist(),
        "low_weight_components": np.flatnonzero(low).tolist(),
        "duplicate_pairs": duplicates,
        "max_overlap": float(overlap[~np.eye(k, dtype=bool)].max()) if k > 1 else 0.0,
        "configurations": len(weights),
        "weight_min": weights.min(axis=0).tolist(),
        "weight_mean": mean_weight.tolist(),
        "weight_max": weights.max(axis=0).tolist(),
    }
