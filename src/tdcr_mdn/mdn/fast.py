"""Inference without torch's per-call overhead: the trained network as compiled numpy code.

Torch spends tens of microseconds per call on dispatch for a network this small; the same
arithmetic in a numba-compiled loop takes a few. :class:`FastGMM` copies a trained model's
weights and returns the mixture in metres, identical to ``TrainedModel.gmm`` up to float32
rounding (the weights are kept in float64 here).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from tdcr_mdn.errors import TdcrError
from tdcr_mdn.mdn.train import TrainedModel


@njit(cache=True, fastmath=True, error_model="numpy")
def _forward(
    x,
    weights,
    biases,
    n_trunk,
    out_means,
    out_prec,
    out_logits,
    centre,
    scale,
    lo,
    span,
    h_a,
    h_b,
    weights_out,
    means_out,
    precision_out,
):
    """One configuration: scaled input -> trunk (SiLU) -> heads -> mixture in metres."""
    n_in = x.shape[0]
    for i in range(n_in):
        h_a[i] = 2.0 * (x[i] - lo[i]) / span[i] - 1.0
    width = n_in
    cur, nxt = h_a, h_b
    for layer in range(n_trunk):
        w, b = weights[layer], biases[layer]
        rows = w.shape[0]
        z = w @ cur[:width]  # BLAS matrix-vector product
        for r in range(rows):
            s = z[r] + b[r]
            nxt[r] = s / (1.0 + math.exp(-s))  # SiLU
        width = rows
        cur, nxt = nxt, cur
    k = out_logits[1].shape[0]
    h = cur[:width]
    logits = out_logits[0] @ h + out_logits[1]
    peak = logits.max()
    total = 0.0
    for j in range(k):
        weights_out[j] = math.exp(logits[j] - peak)
        total += weights_out[j]
    for j in range(k):
        weights_out[j] /= total
    means = out_means[0] @ h + out_means[1]
    for j in range(k):
        for a in range(3):
            means_out[j, a] = means[3 * j + a] * scale[a] + centre[a]
    precision = out_prec[0] @ h + out_prec[1]
    for j in range(6 * k):
        precision_out[j // 6, j % 6] = precision[j]


class FastGMM:
    """The mixture of a trained model at one configuration, in metres: (weights (K,), means
    (K, 3), U (K, 6) in the normalised frame). ``covariances`` converts U when needed."""

    def __init__(self, model: TrainedModel):
        net = model.network
        linear = [m for m in net.trunk if hasattr(m, "weight")]
        self._weights = tuple(m.weight.detach().double().numpy().copy() for m in linear)
        self._biases = tuple(m.bias.detach().double().numpy().copy() for m in linear)

        def pair(m):
            return (
                m.weight.detach().double().numpy().copy(),
                m.bias.detach().double().numpy().copy(),
            )

        self._means, self._prec, self._logits = (
            pair(net.means),
            pair(net.precision),
            pair(net.logits),
        )
        norm = model.normalisation
        self.centre, self.scale = norm.centre.copy(), norm.scale.copy()
        self._lo = norm.limits[:, 0].copy()
        self._span = (norm.limits[:, 1] - norm.limits[:, 0]).copy()
        self.n_tendons = norm.limits.shape[0]
        self.components = net.components
        width = max([self.n_tendons] + [w.shape[0] for w in self._weights])
        self._h = (np.zeros(width), np.zeros(width))
        self.weights = np.zeros(self.components)
        self.means = np.zeros((self.components, 3))
        self.precision = np.zeros((self.components, 6))
        self(np.zeros(self.n_tendons))  # compile (or load from the cache) now

    def __call__(self, displacements: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = np.asarray(displacements, dtype=np.float64)
        if x.shape != (self.n_tendons,):
            raise TdcrError(f"the model takes {self.n_tendons} displacements, got {x.size}")
        _forward(
            x,
            self._weights,
            self._biases,
            len(self._weights),
            self._means,
            self._prec,
            self._logits,
            self.centre,
            self.scale,
            self._lo,
            self._span,
            self._h[0],
            self._h[1],
            self.weights,
            self.means,
            self.precision,
        )
        return self.weights, self.means, self.precision

    def covariances(self) -> np.ndarray:
        """(K, 3, 3) covariances in m^2 of the last call."""
        u = self.precision
        k = len(u)
        ubar = np.zeros((k, 3, 3))
        ubar[:, [0, 1, 2], [0, 1, 2]] = np.exp(u[:, 0:3])
        ubar[:, 0, 1], ubar[:, 0, 2], ubar[:, 1, 2] = u[:, 3], u[:, 4], u[:, 5]
        inverse = np.linalg.inv(ubar)
        return (inverse @ inverse.transpose(0, 2, 1)) * np.outer(self.scale, self.scale)
