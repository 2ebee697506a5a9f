"""The training loss of a pack of networks, the mixture's mean NLL per point of a minibatch,
and its gradient, in one compiled pass.

Torch's autograd evaluates the mixture log-density of Eq. (4) as some twenty elementwise
operations on (batch, points, K) tensors, and as many again backwards, each a separate pass
over memory: at the paper's minibatch (32 configurations x 256 points x K = 10) that was most
of a training step. Here one loop per point computes, for every component, Ubar (x - mu), the
component's log-density, the log-sum-exp over components and the responsibilities
w_k = p_k / p, and accumulates the gradient of

    nll_m = -(1 / (B P)) sum_{b,p} log sum_k exp(log w_k + sum_j U_jj - ||Ubar (x - mu_k)||^2/2
            - (3/2) log(2 pi))

with respect to each configuration's log weights, means and precision parameters U (the layout
of :mod:`tdcr_mdn.mdn.model`):

    d/d log w_k = -w_k / (B P)
    d/d mu_k    = -w_k Ubar^T r / (B P),        r = Ubar (x - mu_k)
    d/d U_jj    = -w_k (1 - r_j Ubar_jj (x - mu_k)_j) / (B P)
    d/d U_01, U_02, U_12 = w_k (r_0 y, r_0 z, r_1 z) / (B P)     ((x, y, z) = x - mu_k)

in float64 from float32 inputs. The gradients are the exact derivatives of the loss that
``-mixture_log_density(...).mean()`` computes (tests/test_mdn_pack.py checks them against
torch's autograd). Each network m of a pack uses its first ``components[m]`` components; the
rest are padding, ignored, with zero gradient.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit

from tdcr_mdn.mdn.fast_network import _exp64

_HALF_LOG_2PI_3 = 1.5 * math.log(2.0 * math.pi)


# reassociation lets the sums over points vectorise; no nnan/ninf: a NaN must come through
_KERNEL_MATH = {"nsz", "arcp", "contract", "reassoc"}


@njit(cache=True, fastmath=_KERNEL_MATH, error_model="numpy", boundscheck=False)
def _mixture_nll(points, log_weights, means, u, components, gradient, g_log_w, g_means, g_u):
    """Sum of log p over each network's points: out (M,) float64 (NaN where a network's
    parameters are not finite). points (Mp, B, 3, P) with Mp = M (each network its own points)
    or 1 (shared), coordinates first so that the loops over points vectorise; log_weights (M,
    B, K), means (M, B, K, 3), u (M, B, K, 6), float32; components (M,) int64. When
    ``gradient``, g_* (the inputs' shapes, float32) receive the gradient of -sum log p / (B P).
    The exponentials by :func:`~tdcr_mdn.mdn.fast_network._exp64`."""
    n_models, n_batch, n_components = log_weights.shape
    n_points = points.shape[3]
    point_stride = 0 if points.shape[0] == 1 else 1  # shared points: network 0's
    scale = 1.0 / (n_batch * n_points)
    out = np.zeros(n_models)
    for m in range(n_models):
        level_flat = np.empty(n_components * n_points)
        level = level_flat.reshape((n_components, n_points))
        bits = np.empty(n_components * n_points, np.int64)
        top, inverse = np.empty(n_points), np.empty(n_points)
        k_used = components[m]
        pm = np.int64(m) * point_stride
        total = 0.0
        for b in range(n_batch):
            finite = True
            for k in range(k_used):
                for j in range(6):
                    finite &= np.isfinite(u[m, b, k, j])
                for j in range(3):
                    finite &= np.isfinite(means[m, b, k, j])
                finite &= np.isfinite(log_weights[m, b, k])
            if not finite:
                total = np.nan
                continue
            px, py, pz = points[pm, b, 0], points[pm, b, 1], points[pm, b, 2]
            for k in range(k_used):
                d0 = math.exp(u[m, b, k, 0])
                d1 = math.exp(u[m, b, k, 1])
                d2 = math.exp(u[m, b, k, 2])
                a, c, e = u[m, b, k, 3], u[m, b, k, 4], u[m, b, k, 5]
                const = (
                    log_weights[m, b, k]
                    + (u[m, b, k, 0] + u[m, b, k, 1] + u[m, b, k, 2])
                    - _HALF_LOG_2PI_3
                )
                mx, my, mz = means[m, b, k, 0], means[m, b, k, 1], means[m, b, k, 2]
                for p in range(n_points):
                    x = px[p] - mx
                    y = py[p] - my
                    z = pz[p] - mz
                    s0 = d0 * x + a * y + c * z
                    s1 = d1 * y + e * z
                    s2 = d2 * z
                    level[k, p] = const - 0.5 * (s0 * s0 + s1 * s1 + s2 * s2)
            for p in range(n_points):
                top[p] = level[0, p]
            for k in range(1, k_used):
                for p in range(n_points):
                    top[p] = max(top[p], level[k, p])
            for k in range(k_used):
                for p in range(n_points):
                    level[k, p] -= top[p]
            used = level_flat[: k_used * n_points]
            _exp64(used, used, bits[: used.size])
            for p in range(n_points):
                inverse[p] = level[0, p]
            for k in range(1, k_used):
                for p in range(n_points):
                    inverse[p] += level[k, p]
            for p in range(n_points):
                total += top[p] + math.log(inverse[p])
                inverse[p] = 1.0 / inverse[p]
            if not gradient:
                continue
            for k in range(n_components):
                if k >= k_used:
                    g_log_w[m, b, k] = 0.0
                    g_means[m, b, k, :] = 0.0
                    g_u[m, b, k, :] = 0.0
                    continue
                d0 = math.exp(u[m, b, k, 0])
                d1 = math.exp(u[m, b, k, 1])
                d2 = math.exp(u[m, b, k, 2])
                a, c, e = u[m, b, k, 3], u[m, b, k, 4], u[m, b, k, 5]
                mx, my, mz = means[m, b, k, 0], means[m, b, k, 1], means[m, b, k, 2]
                sw = sr0 = sr1 = sr2 = t0 = t1 = t2 = ty = tz = tz1 = 0.0
                # r = Ubar (x - mu) again: recomputing it costs less than storing it
                for p in range(n_points):
                    w = level[k, p] * inverse[p]  # the responsibility
                    x = px[p] - mx
                    y = py[p] - my
                    z = pz[p] - mz
                    s0 = w * (d0 * x + a * y + c * z)
                    s1 = w * (d1 * y + e * z)
                    s2 = w * (d2 * z)
                    sw += w
                    sr0 += s0
                    sr1 += s1
                    sr2 += s2
                    t0 += s0 * x
                    t1 += s1 * y
                    t2 += s2 * z
                    ty += s0 * y
                    tz += s0 * z
                    tz1 += s1 * z
                g_log_w[m, b, k] = -scale * sw
                # Ubar^T r: d(||r||^2 / 2) / d(x - mu)
                g_means[m, b, k, 0] = -scale * (d0 * sr0)
                g_means[m, b, k, 1] = -scale * (a * sr0 + d1 * sr1)
                g_means[m, b, k, 2] = -scale * (c * sr0 + e * sr1 + d2 * sr2)
                g_u[m, b, k, 0] = -scale * (sw - d0 * t0)
                g_u[m, b, k, 1] = -scale * (sw - d1 * t1)
                g_u[m, b, k, 2] = -scale * (sw - d2 * t2)
                g_u[m, b, k, 3] = scale * ty
                g_u[m, b, k, 4] = scale * tz
                g_u[m, b, k, 5] = scale * tz1
        out[m] = total
    return out


def coordinates_first(points: np.ndarray) -> np.ndarray:
    """(Mp, B, P, 3) points as the kernel reads them: (Mp, B, 3, P) float32, contiguous."""
    return np.ascontiguousarray(np.asarray(points).transpose(0, 1, 3, 2), np.float32)


def mixture_nll_sums(
    points: np.ndarray,
    log_weights: np.ndarray,
    means: np.ndarray,
    u: np.ndarray,
    components: np.ndarray,
) -> np.ndarray:
    """Sum over each network's B x P points of log p (nats, in the parameters' frame), no
    gradient: (M,) float64. Shapes as :class:`PackNLL`'s."""
    empty = np.empty((0, 0, 0), np.float32)
    return _mixture_nll(
        coordinates_first(points),
        np.ascontiguousarray(log_weights, np.float32),
        np.ascontiguousarray(means, np.float32),
        np.ascontiguousarray(u, np.float32),
        np.ascontiguousarray(components, np.int64),
        False,
        empty,
        empty[..., None],
        empty[..., None],
    )


class PackNLL(torch.autograd.Function):
    """(M,) mean NLL per point of each network's minibatch (nats, normalised frame, without
    the normalisation's log-Jacobian), differentiable in log weights (M, B, K), means (M, B, K,
    3) and U (M, B, K, 6). ``points`` (M or 1, B, P, 3) float32 and ``components`` (M,) int64
    are numpy arrays (constants). The gradient is computed in the forward pass, where the
    responsibilities are at hand, so no (B, P, K) tensor is ever stored."""

    @staticmethod
    def forward(ctx, log_weights, means, u, points, components):
        lw = log_weights.detach().contiguous().numpy()
        mu = means.detach().contiguous().numpy()
        uu = u.detach().contiguous().numpy()
        grads = np.empty_like(lw), np.empty_like(mu), np.empty_like(uu)
        sums = _mixture_nll(coordinates_first(points), lw, mu, uu, components, True, *grads)
        ctx.save_for_backward(*(torch.from_numpy(g) for g in grads))
        n = points.shape[1] * points.shape[2]
        return torch.from_numpy(-sums / n).to(log_weights.dtype)

    @staticmethod
    def backward(ctx, grad_output):
        per_model = grad_output.to(torch.float32)
        g_log_w, g_means, g_u = ctx.saved_tensors
        return (
            g_log_w * per_model[:, None, None],
            g_means * per_model[:, None, None, None],
            g_u * per_model[:, None, None, None],
            None,
            None,
        )
