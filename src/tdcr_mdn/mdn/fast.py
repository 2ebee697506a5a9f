"""Inference without torch's per-call overhead: the trained network as compiled numpy code.

Torch spends tens of microseconds per call on dispatch for a network this small; the same
arithmetic in a numba-compiled loop takes a few. :class:`FastGMM` copies a trained model's
weights and returns the mixture in metres (:meth:`FastGMM.mixture`, a
:class:`~tdcr_mdn.mdn.gmm.GaussianMixture`), equal to ``TrainedModel.gmm`` up to float32
rounding (it computes in float32, as torch does for this network; the outputs are float64
arrays). The float64 network with its input gradient is :mod:`tdcr_mdn.mdn.fast_network`.

Where the time goes, for the paper-scale network (4 -> 3 x 128 -> 100, K = 10): about half of
the 4-4.5 µs is the floor that ``benchmarks/mdn_speed.py`` measures, numba's dispatch and one
read of the 186 kB of weights from L2 (they do not fit L1). The rest is kept small: the
matrix-vector products four rows at a time, the SiLU's exponential by range reduction and a
polynomial that the compiler vectorises (libm's scalar ``expf`` cost 1.8 µs), contiguous loads
(numba's wrap-around of negative indices turns indexed loads into gathers), no subnormal
products, and few arguments, because numba's dispatch checks each one (docs/design.md).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit

from tdcr_mdn.errors import TdcrError
from tdcr_mdn.mdn.gmm import GaussianMixture
from tdcr_mdn.mdn.trained import TrainedModel

# exp(-z) = 2**k exp(r): k = round(-z / ln 2), r = -z - k ln 2 with ln 2 split in two (Cody and
# Waite) so that k ln2_high is exact in float32 and r keeps its digits; exp(r) by its Taylor
# series to degree 7 on |r| <= ln(2)/2 (truncation error below 0.35**8 / 8! < 5e-9 relative).
_LN2_HIGH = np.float32(0.693359375)  # 9 significant bits: k * _LN2_HIGH is exact for |k| < 2**15
_LN2_LOW = np.float32(math.log(2.0) - 0.693359375)
_INV_LN2 = np.float32(1.0 / math.log(2.0))
_T0, _T1, _T2, _T3, _T4, _T5, _T6, _T7 = (np.float32(1.0 / math.factorial(n)) for n in range(8))
_FLUSH_BELOW = np.float32(1e-20)
ROWS_PER_BLOCK = 4  # rows per block in the forward pass (its four accumulators)
# (x, params, layout, work, out) of the forward pass, and of the two timing kernels beside it
_KERNEL_SIGNATURE = "void(float64[::1], float32[::1], int64[::1], float32[:, ::1], float64[::1])"
# no reassociation here (it would undo the split); the matrix products below need it
_NO_REASSOCIATION = {"nnan", "ninf", "nsz", "contract", "afn"}


@njit(cache=True, fastmath=_NO_REASSOCIATION, error_model="numpy", boundscheck=False)
def _silu(z, scale_bits, poly):
    """z <- z * sigmoid(z) = z / (1 + exp(-z)) in place, in float32, in two loops that
    vectorise: exp(-z) = 2**k exp(r) as above, 2**k built in the exponent bits of
    ``scale_bits``; k is clamped to the normal floats (z below -87 or above 87, where the SiLU
    is 0 or z to float32 precision). Outputs below 1e-20 in magnitude become 0."""
    n = z.size
    exponent = scale_bits.view(np.int32)
    for i in range(n):
        m = -z[i]
        k = np.floor(m * _INV_LN2 + np.float32(0.5))
        k = min(max(k, np.float32(-126.0)), np.float32(126.0))
        r = (m - k * _LN2_HIGH) - k * _LN2_LOW
        p = _T7
        p = p * r + _T6
        p = p * r + _T5
        p = p * r + _T4
        p = p * r + _T3
        p = p * r + _T2
        p = p * r + _T1
        p = p * r + _T0
        exponent[i] = (np.int32(k) + np.int32(127)) << 23
        poly[i] = p
    for i in range(n):
        v = z[i] / (np.float32(1.0) + poly[i] * scale_bits[i])
        # flush |SiLU| < 1e-20 (z below about -50) to zero: such a unit's products with the next
        # layer's weights would be subnormal floats, which cost the CPU ~100 cycles each
        z[i] = v if abs(v) >= _FLUSH_BELOW else np.float32(0.0)


@njit(_KERNEL_SIGNATURE, cache=True, fastmath=True, error_model="numpy", boundscheck=False)
def _forward(x, params, layout, work, out):
    """One configuration: scaled input -> trunk (SiLU) -> heads -> mixture in metres.

    float32 throughout, as the network was trained. params holds, flat: lo and span (inputs),
    centre and scale (points), then per layer (the trunk's, then the three heads as one: means
    3K, precision 6K, logits K) its weight matrix, row-major, and its bias, every block starting
    on a multiple of 16 floats (64 bytes, a cache line) so that the dot products run on aligned
    vectors. Every layer's rows are padded with zeros to a multiple of ROWS_PER_BLOCK, and the
    next layer's columns with them (a padded unit is SiLU(0) = 0 and meets zero weights).
    layout holds (inputs, trunk layers, K, then per layer its padded output width and the
    offsets of its matrix and bias in params). work is float32 scratch (4 x max(width, 10 K));
    out (float64, 10 K) receives the weights (K), the means (3 K, m) and the precision factors
    U (6 K, normalised frame).
    """
    n_in, n_trunk, k = layout[0], layout[1], layout[2]
    if x.size != n_in:
        raise ValueError("wrong number of displacements")
    cur, nxt = work[0], work[1]
    for i in range(n_in):
        cur[i] = np.float32(2.0) * (np.float32(x[i]) - params[i]) / params[n_in + i] - 1
    width = n_in
    for layer in range(n_trunk + 1):
        rows, matrix, bias = layout[3 + 3 * layer : 6 + 3 * layer]
        # four rows at a time (rows are padded to a multiple): each load of the input serves
        # four products, and four reductions overlap
        for r in range(0, rows, ROWS_PER_BLOCK):
            # slices, so that the loop index is known non-negative: numba's wrap-around of
            # negative indices would otherwise turn the loads into gathers
            start = matrix + r * width
            w0 = params[start : start + width]
            w1 = params[start + width : start + 2 * width]
            w2 = params[start + 2 * width : start + 3 * width]
            w3 = params[start + 3 * width : start + 4 * width]
            a0 = a1 = a2 = a3 = np.float32(0.0)
            for c in range(width):
                v = cur[c]
                a0 += w0[c] * v
                a1 += w1[c] * v
                a2 += w2[c] * v
                a3 += w3[c] * v
            nxt[r] = a0 + params[bias + r]
            nxt[r + 1] = a1 + params[bias + r + 1]
            nxt[r + 2] = a2 + params[bias + r + 2]
            nxt[r + 3] = a3 + params[bias + r + 3]
        if layer < n_trunk:
            _silu(nxt[:rows], work[2, :rows], work[3, :rows])
        width = rows
        cur, nxt = nxt, cur
    centre, scale = params[2 * n_in : 2 * n_in + 3], params[2 * n_in + 3 : 2 * n_in + 6]
    for j in range(k):
        for a in range(3):
            out[k + 3 * j + a] = cur[3 * j + a] * scale[a] + centre[a]
    for j in range(6 * k):
        out[4 * k + j] = cur[3 * k + j]
    peak = cur[9 * k]
    for j in range(1, k):
        peak = max(peak, cur[9 * k + j])
    total = 0.0
    for j in range(k):
        out[j] = math.exp(cur[9 * k + j] - peak)
        total += out[j]
    for j in range(k):
        out[j] /= total


def _aligned_float32(values: np.ndarray) -> np.ndarray:
    """A float32 copy of ``values`` whose first element sits on a 64-byte boundary."""
    buffer = np.empty(values.size + 16, dtype=np.float32)
    start = (-buffer.ctypes.data // 4) % 16
    aligned = buffer[start : start + values.size]
    aligned[:] = values
    return aligned


@njit(_KERNEL_SIGNATURE, cache=True, fastmath=True, boundscheck=False)
def _read_weights(x, params, layout, work, out):
    """The least a call of the forward pass costs: its arguments, one vectorised read of every
    weight (a sum, stored so that it is not optimised away), no arithmetic on them."""
    total = np.float32(x[0])
    for i in range(params.size):
        total += params[i]
    work[0, 0] = total


@njit(_KERNEL_SIGNATURE, cache=True)
def _dispatch_only(x, params, layout, work, out):
    """A call with the forward pass's arguments that does nothing: numba's dispatch alone."""
    work[0, 0] = x[0]


# one signature each: other inputs are converted, not compiled for
for _kernel in (_forward, _read_weights, _dispatch_only):
    _kernel.disable_compile()


class FastGMM:
    """The mixture of a trained model at one configuration, compiled: :meth:`mixture` returns
    it as a :class:`~tdcr_mdn.mdn.gmm.GaussianMixture` in metres; calling the object is the
    allocation-free pass under it, which returns the network's raw outputs (weights (K,),
    means (K, 3) m, U (K, 6) in the normalised frame) as views that the next call overwrites."""

    def __init__(self, model: TrainedModel):
        net = model.network
        norm = model.normalisation
        linear = [m for m in net.trunk if hasattr(m, "weight")]
        layers = [(m.weight, m.bias) for m in linear]
        heads = (net.means, net.precision, net.logits)
        layers.append((torch.cat([m.weight for m in heads]), torch.cat([m.bias for m in heads])))
        n_in = norm.limits.shape[0]
        parts = [norm.limits[:, 0], norm.limits[:, 1] - norm.limits[:, 0], norm.centre, norm.scale]
        used = 2 * n_in + 6
        layout = [n_in, len(linear), net.components]

        def place(block: np.ndarray) -> int:
            nonlocal used
            pad = -used % 16
            parts.extend([np.zeros(pad), block.ravel()])
            used += pad + block.size
            return used - block.size

        width = n_in
        for weight, bias in layers:
            weight = weight.detach().double().numpy()
            rows = -(-weight.shape[0] // ROWS_PER_BLOCK) * ROWS_PER_BLOCK
            padded = np.zeros((rows, width))
            padded[: weight.shape[0], : weight.shape[1]] = weight
            biases = np.zeros(rows)
            biases[: weight.shape[0]] = bias.detach().double().numpy()
            layout += [rows, place(padded), place(biases)]
            width = rows
        self._params = _aligned_float32(np.concatenate(parts))
        self.n_tendons = n_in
        self.components = k = net.components
        self.scale = norm.scale.copy()
        self._layout = np.array(layout, dtype=np.int64)
        widths = layout[3::3]
        size = max([n_in, *widths, 10 * k]) + 15
        size -= size % 16  # every row on a cache line too
        self._work = _aligned_float32(np.zeros(4 * size)).reshape(4, size)
        self._out = np.zeros(10 * k)
        self.weights = self._out[:k]
        self.means = self._out[k : 4 * k].reshape(k, 3)
        self.precision = self._out[4 * k :].reshape(k, 6)

    def __call__(self, displacements: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        try:
            _forward(displacements, self._params, self._layout, self._work, self._out)
        except (TypeError, ValueError):  # not a contiguous float64 vector of the right size
            x = np.ascontiguousarray(displacements, dtype=np.float64)
            if x.shape != (self.n_tendons,):
                raise TdcrError(
                    f"the model takes {self.n_tendons} displacements, got {x.size}"
                ) from None
            _forward(x, self._params, self._layout, self._work, self._out)
        return self.weights, self.means, self.precision

    def floor_call(self, displacements: np.ndarray) -> None:
        """For timing: the floor under :meth:`__call__`, a compiled call with the same
        arguments that reads every weight once and computes nothing (the results of the last
        call are kept). ``displacements``: a contiguous float64 vector."""
        _read_weights(displacements, self._params, self._layout, self._work, self._out)

    def dispatch_call(self, displacements: np.ndarray) -> None:
        """For timing: a compiled call with the same arguments that does nothing."""
        _dispatch_only(displacements, self._params, self._layout, self._work, self._out)

    @property
    def weight_bytes(self) -> int:
        """Bytes of the weights (and padding) that every call reads."""
        return int(self._params.nbytes)

    def mixture(self, displacements: np.ndarray) -> GaussianMixture:
        """The mixture at (M,) displacements, m, in arrays of its own."""
        weights, means, _ = self(displacements)
        return GaussianMixture(weights.copy(), means.copy(), self._precision_factors())

    def _precision_factors(self) -> np.ndarray:
        """(K, 3, 3) upper-triangular Ubar of the last call, in metres (Sigma^-1 = Ubar^T Ubar):
        U's diagonal exponentiated, each column divided by the normalisation's scale."""
        u = self.precision
        ubar = np.zeros((len(u), 3, 3))
        ubar[:, [0, 1, 2], [0, 1, 2]] = np.exp(u[:, 0:3])
        ubar[:, 0, 1], ubar[:, 0, 2], ubar[:, 1, 2] = u[:, 3], u[:, 4], u[:, 5]
        return ubar / self.scale[None, None, :]
