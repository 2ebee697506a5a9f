"""The trained network in float64 with its gradient with respect to the input, compiled, for
inverse kinematics: SLSQP needs the objective's exact gradient at one configuration at a time,
and torch's autograd costs about 0.3 ms a call for this network where the arithmetic is a few
µs. The float32 pass that planning calls is :mod:`tdcr_mdn.mdn.fast`.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit

from tdcr_mdn.errors import TdcrError

# layout64: (inputs, trunk layers, K, then per layer its rows, columns, and the offsets of its
# weight matrix (row-major) and bias in params64). The heads are one layer, outputs in the
# order means (3K), U (6K), logits (K), in the normalised frame as the torch network's.
_EXP64_TAYLOR = tuple(1.0 / math.factorial(n) for n in range(14))  # degree 13: < 5e-18 relative
_EXP64_LN2_HIGH = 0.693145751953125  # 21 significant bits: k * _EXP64_LN2_HIGH exact
_EXP64_LN2_LOW = 1.4286068203094172321214581765680755e-06  # ln 2 - the above, to 35 digits
_EXP64_INV_LN2 = 1.0 / math.log(2.0)
_EXP64_ROUND = 1.5 * 2.0**52  # x + this - this: x rounded to an integer (|x| < 2**51)
_EXP64_ROUND_BITS = np.float64(_EXP64_ROUND).view(np.int64)  # the integer 0 so written
# no reassociation or infinity assumptions in the SiLU (exp(-a) may overflow to inf: s = 0)
_SILU64_MATH = {"nsz", "contract"}


@njit(cache=True, fastmath=_SILU64_MATH, error_model="numpy", boundscheck=False)
def _exp64(x, out, bits):
    """out <- exp(x) for x (n,) float64 (out may be x), in loops that vectorise, where libm's
    exp does not: exp(x) = 2**k exp(r), k = round(x / ln 2) clamped to the normal floats, r by
    Cody and Waite's split, exp(r) by its Taylor series to degree 13 (within an ulp or two);
    0 below x = -708 (where exp underflows to subnormals). bits (n,) int64 scratch. k is
    rounded by adding 1.5 * 2**52 (its integer then sits in the double's low bits, read as an
    int64), since a float to int64 conversion does not vectorise without AVX-512."""
    t0, t1, t2, t3, t4, t5, t6, t7, t8, t9, t10, t11, t12, t13 = _EXP64_TAYLOR
    shifted = bits.view(np.float64)
    for i in range(x.size):
        m = x[i]
        t = min(max(m * _EXP64_INV_LN2, -1022.0), 1022.0) + _EXP64_ROUND
        k = t - _EXP64_ROUND
        r = (m - k * _EXP64_LN2_HIGH) - k * _EXP64_LN2_LOW
        p = ((((((t13 * r + t12) * r + t11) * r + t10) * r + t9) * r + t8) * r + t7) * r + t6
        p = (((((p * r + t5) * r + t4) * r + t3) * r + t2) * r + t1) * r + t0
        shifted[i] = t
        out[i] = p if m >= -708.0 else 0.0
    for i in range(x.size):
        bits[i] = (bits[i] - _EXP64_ROUND_BITS + np.int64(1023)) << 52
    for i in range(x.size):
        out[i] *= shifted[i]


@njit(cache=True, fastmath=_SILU64_MATH, error_model="numpy", boundscheck=False)
def _silu64(a, post, sig, bits):
    """post <- a * s, sig <- s = 1 / (1 + exp(-a)) for pre-activations a (n,), float64
    (:func:`_exp64`; exp(-a) may overflow to inf: s = 0). bits (n,) int64 scratch."""
    for i in range(a.size):
        sig[i] = -a[i]
    _exp64(sig, sig, bits)
    for i in range(a.size):
        s = 1.0 / (1.0 + sig[i])
        sig[i] = s
        post[i] = a[i] * s


@njit(cache=True, fastmath=True, error_model="numpy", boundscheck=False)
def _forward64(z, params, layout, post, sig, bits, raw, log_w, means, u):
    """One configuration z (M,) of scaled inputs: the trunk's activations into post (layers
    + 1, width; post[0] = z) and their sigmoids into sig (layers, width), kept for the
    backward pass; the heads' outputs into raw (10 K) and from them the log weights (K;
    log-softmax), means (K, 3) and U (K, 6)."""
    n_in, n_trunk, k = layout[0], layout[1], layout[2]
    for i in range(n_in):
        post[0, i] = z[i]
    for layer in range(n_trunk + 1):
        rows, cols, matrix, bias = layout[3 + 4 * layer : 7 + 4 * layer]
        x = post[layer, :cols]
        out = raw if layer == n_trunk else post[layer + 1]
        for r in range(rows):
            w = params[matrix + r * cols : matrix + (r + 1) * cols]
            acc = params[bias + r]
            for c in range(cols):
                acc += w[c] * x[c]
            out[r] = acc
        if layer < n_trunk:
            _silu64(post[layer + 1, :rows], post[layer + 1, :rows], sig[layer, :rows], bits[:rows])
    for j in range(k):
        for a in range(3):
            means[j, a] = raw[3 * j + a]
        for a in range(6):
            u[j, a] = raw[3 * k + 6 * j + a]
    peak = raw[9 * k]
    for j in range(1, k):
        peak = max(peak, raw[9 * k + j])
    total = 0.0
    for j in range(k):
        total += math.exp(raw[9 * k + j] - peak)
    shift = peak + math.log(total)
    for j in range(k):
        log_w[j] = raw[9 * k + j] - shift


@njit(cache=True, fastmath=True, error_model="numpy", boundscheck=False)
def _input_gradient64(params, layout, post, sig, log_w, g_log_w, g_means, g_u, scratch, out):
    """The vector-Jacobian product of the last :func:`_forward64`: the gradient of a scalar
    with respect to z (out, M) from its gradient with respect to the log weights (K), means
    (K, 3) and U (K, 6). Backwards: log-softmax (g_logit = g_log_w - softmax * sum g_log_w),
    then per layer g_x = W^T g_a, through the SiLU h = a s as g_a = g_h (s + h (1 - s)), s the
    sigmoid. scratch (3, width) float64."""
    n_trunk, k = layout[1], layout[2]
    g_raw = scratch[2]
    summed = 0.0
    for j in range(k):
        summed += g_log_w[j]
    for j in range(k):
        for a in range(3):
            g_raw[3 * j + a] = g_means[j, a]
        for a in range(6):
            g_raw[3 * k + 6 * j + a] = g_u[j, a]
        g_raw[9 * k + j] = g_log_w[j] - math.exp(log_w[j]) * summed
    upstream = g_raw
    for layer in range(n_trunk, -1, -1):
        rows, cols, matrix = layout[3 + 4 * layer], layout[4 + 4 * layer], layout[5 + 4 * layer]
        below = out if layer == 0 else scratch[layer % 2]
        below[:cols] = 0.0
        for r in range(rows):
            g = upstream[r]
            if layer < n_trunk:  # through this layer's SiLU
                s = sig[layer, r]
                g *= s + post[layer + 1, r] * (1.0 - s)
            w = params[matrix + r * cols : matrix + (r + 1) * cols]
            for c in range(cols):
                below[c] += w[c] * g
        upstream = below


@njit(cache=True, error_model="numpy", boundscheck=False)
def _dense64_batch(x, params, matrix, bias, out):
    """out (B, rows) <- x (B, cols) W^T + b for the layer whose weights (row-major) and bias
    start at ``matrix`` and ``bias`` in params: one matrix product (BLAS's dgemm; one
    configuration at a time would read every weight B times)."""
    rows, cols = out.shape[1], x.shape[1]
    weights = params[matrix : matrix + rows * cols].reshape(rows, cols)
    np.dot(x, weights.T, out)
    for b in range(x.shape[0]):
        for r in range(rows):
            out[b, r] += params[bias + r]


@njit(cache=True, error_model="numpy", boundscheck=False)
def _forward64_batch(z, params, layout, log_w, means, u):
    """Configurations z (B, M) at once, layer by layer (:func:`_dense64_batch`, the SiLU of
    :func:`_silu64`): log weights (B, K), means (B, K, 3) and U (B, K, 6) written."""
    n_trunk, k, n = layout[1], layout[2], z.shape[0]
    h = z
    for layer in range(n_trunk + 1):
        rows, matrix, bias = layout[3 + 4 * layer], layout[5 + 4 * layer], layout[6 + 4 * layer]
        a = np.empty((n, rows))
        _dense64_batch(h, params, matrix, bias, a)
        if layer < n_trunk:
            flat = a.reshape(n * rows)
            _silu64(flat, flat, np.empty(n * rows), np.empty(n * rows, dtype=np.int64))
        h = a
    for b in range(n):
        for j in range(k):
            for c in range(3):
                means[b, j, c] = h[b, 3 * j + c]
            for c in range(6):
                u[b, j, c] = h[b, 3 * k + 6 * j + c]
        peak = h[b, 9 * k]
        for j in range(1, k):
            peak = max(peak, h[b, 9 * k + j])
        total = 0.0
        for j in range(k):
            total += math.exp(h[b, 9 * k + j] - peak)
        shift = peak + math.log(total)
        for j in range(k):
            log_w[b, j] = h[b, 9 * k + j] - shift


class FastNetwork:
    """The mixture network of a trained model in float64, compiled: :meth:`forward` at one
    scaled configuration z (M,) returns views (log weights (K,), means (K, 3), U (K, 6), the
    normalised frame, as ``MixtureDensityNetwork.forward``) that the next call overwrites;
    :meth:`input_gradient` is the vector-Jacobian product of that call; :meth:`batch` many
    configurations at once. Equal to the torch network in float64 up to rounding (summation
    order, the SiLU's exponential). TdcrError for a network that is not a
    :class:`~tdcr_mdn.mdn.model.MixtureDensityNetwork` of Linear and SiLU layers."""

    def __init__(self, network: torch.nn.Module):
        from tdcr_mdn.mdn.model import MixtureDensityNetwork

        modules = list(getattr(network, "trunk", []))
        linear = modules[0::2]
        if (
            not isinstance(network, MixtureDensityNetwork)
            or not all(isinstance(m, torch.nn.Linear) for m in linear)
            or not all(isinstance(m, torch.nn.SiLU) for m in modules[1::2])
        ):
            raise TdcrError("the compiled network takes a MixtureDensityNetwork (Linear, SiLU)")
        heads = (network.means, network.precision, network.logits)
        layers = [(m.weight, m.bias) for m in linear]
        layers.append((torch.cat([m.weight for m in heads]), torch.cat([m.bias for m in heads])))
        self.components = k = network.components
        self.n_tendons = n_in = layers[0][0].shape[1]
        layout, parts, used = [n_in, len(linear), k], [], 0
        for weight, bias in layers:
            w = weight.detach().double().numpy()
            layout += [w.shape[0], w.shape[1], used, used + w.size]
            parts += [w.ravel(), bias.detach().double().numpy()]
            used += w.size + w.shape[0]
        self._params = np.ascontiguousarray(np.concatenate(parts))
        self._layout = np.array(layout, dtype=np.int64)
        width = max([n_in, 10 * k, *layout[3::4]])
        self._post = np.zeros((len(linear) + 1, width))
        self._sig = np.zeros((max(1, len(linear)), width))
        self._bits = np.zeros(width, dtype=np.int64)
        self._raw = np.zeros(10 * k)
        self._scratch = np.zeros((3, width))
        self.log_weights, self.means, self.precision = (
            np.zeros(k),
            np.zeros((k, 3)),
            np.zeros((k, 6)),
        )

    def _state(self) -> tuple:
        return self._params, self._layout, self._post, self._sig, self._bits, self._raw

    def forward(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(log weights (K,), means (K, 3), U (K, 6)) at scaled inputs z (M,), float64."""
        z = np.ascontiguousarray(z, dtype=np.float64)
        if z.shape != (self.n_tendons,):
            raise TdcrError(f"the model takes {self.n_tendons} displacements, got {z.size}")
        _forward64(z, *self._state(), self.log_weights, self.means, self.precision)
        return self.log_weights, self.means, self.precision

    def input_gradient(
        self, g_log_w: np.ndarray, g_means: np.ndarray, g_u: np.ndarray
    ) -> np.ndarray:
        """(M,) d(scalar)/dz at the last :meth:`forward`'s z, given d(scalar)/d(its outputs)."""
        out = np.empty(self.n_tendons)
        _input_gradient64(
            self._params,
            self._layout,
            self._post,
            self._sig,
            self.log_weights,
            g_log_w,
            g_means,
            g_u,
            self._scratch,
            out,
        )
        return out

    def batch(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(log weights (B, K), means (B, K, 3), U (B, K, 6)) at scaled inputs z (B, M)."""
        z = np.ascontiguousarray(z, dtype=np.float64)
        if z.ndim != 2 or z.shape[1] != self.n_tendons:
            raise TdcrError(f"the model takes {self.n_tendons} displacements, got {z.shape}")
        b, k = len(z), self.components
        log_w, means, u = np.empty((b, k)), np.empty((b, k, 3)), np.empty((b, k, 6))
        _forward64_batch(z, self._params, self._layout, log_w, means, u)
        return log_w, means, u
