"""Inference without torch's per-call overhead: the trained network as compiled numpy code.

Torch spends tens of microseconds per call on dispatch for a network this small; the same
arithmetic in a numba-compiled loop takes a few. :class:`FastGMM` copies a trained model's
weights and returns the mixture in metres, equal to ``TrainedModel.gmm`` up to float32 rounding
(it computes in float32, as torch does for this network; the outputs are float64 arrays).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from tdcr_mdn.errors import TdcrError
from tdcr_mdn.mdn.train import TrainedModel


@njit(cache=True, fastmath=True, error_model="numpy")
def _forward(x, params, layout, work, weights_out, means_out, precision_out):
    """One configuration: scaled input -> trunk (SiLU) -> heads -> mixture in metres.

    float32 throughout, as the network was trained: params holds, flat, lo and span (inputs),
    centre and scale (points), then per trunk layer its weight matrix transposed (inputs x
    outputs, so that the inner loop runs over contiguous outputs and vectorises) and its bias,
    then the three heads as one transposed matrix (means 3K, precision 6K, logits K) and their
    biases; layout holds (inputs, trunk layers, K, widths of the trunk layers...). work is
    scratch (2 x max(width, 10 K)).
    """
    n_in, n_trunk, k = layout[0], layout[1], layout[2]
    lo, span = params[0:n_in], params[n_in : 2 * n_in]
    centre, scale = params[2 * n_in : 2 * n_in + 3], params[2 * n_in + 3 : 2 * n_in + 6]
    offset = 2 * n_in + 6
    cur, nxt = work[0], work[1]
    for i in range(n_in):
        cur[i] = 2.0 * (x[i] - lo[i]) / span[i] - 1.0
    width = n_in
    for layer in range(n_trunk + 1):
        rows = layout[3 + layer] if layer < n_trunk else 10 * k
        wt = params[offset : offset + rows * width].reshape((width, rows))
        offset += rows * width
        for r in range(rows):
            nxt[r] = params[offset + r]
        offset += rows
        for c in range(width):
            v = cur[c]
            for r in range(rows):
                nxt[r] += wt[c, r] * v
        if layer < n_trunk:
            for r in range(rows):
                z = nxt[r]
                nxt[r] = z / (np.float32(1.0) + np.exp(-z))  # SiLU, in float32
        width = rows
        cur, nxt = nxt, cur
    for j in range(k):
        for a in range(3):
            means_out[j, a] = cur[3 * j + a] * scale[a] + centre[a]
    for j in range(6 * k):
        precision_out[j // 6, j % 6] = cur[3 * k + j]
    peak = cur[9 * k]
    for j in range(1, k):
        peak = max(peak, cur[9 * k + j])
    total = 0.0
    for j in range(k):
        weights_out[j] = math.exp(cur[9 * k + j] - peak)
        total += weights_out[j]
    for j in range(k):
        weights_out[j] /= total


class FastGMM:
    """The mixture of a trained model at one configuration, in metres: (weights (K,), means
    (K, 3), U (K, 6) in the normalised frame). ``covariances`` converts U when needed."""

    def __init__(self, model: TrainedModel):
        net = model.network
        norm = model.normalisation
        linear = [m for m in net.trunk if hasattr(m, "weight")]

        def weights(*modules):
            matrix = np.concatenate([m.weight.detach().double().numpy() for m in modules])
            bias = np.concatenate([m.bias.detach().double().numpy() for m in modules])
            return [matrix.T.ravel(), bias]

        parts = [norm.limits[:, 0], norm.limits[:, 1] - norm.limits[:, 0], norm.centre, norm.scale]
        for m in linear:
            parts += weights(m)
        parts += weights(net.means, net.precision, net.logits)
        self._params = np.ascontiguousarray(np.concatenate(parts), dtype=np.float32)
        self.n_tendons = norm.limits.shape[0]
        self.components = net.components
        self.scale = norm.scale.copy()
        widths = [m.weight.shape[0] for m in linear]
        self._layout = np.array(
            [self.n_tendons, len(linear), self.components, *widths], dtype=np.int64
        )
        size = max([self.n_tendons, *widths, 10 * self.components])
        self._work = np.zeros((2, size), dtype=np.float32)
        self.weights = np.zeros(self.components)
        self.means = np.zeros((self.components, 3))
        self.precision = np.zeros((self.components, 6))
        self(np.zeros(self.n_tendons))  # compile (or load from the cache) now

    def __call__(self, displacements: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = displacements
        if type(x) is not np.ndarray or x.dtype != np.float64:
            x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.n_tendons,):
            raise TdcrError(f"the model takes {self.n_tendons} displacements, got {x.size}")
        _forward(
            x, self._params, self._layout, self._work, self.weights, self.means, self.precision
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
