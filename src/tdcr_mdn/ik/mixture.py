"""The mixture's part of the IK objective, compiled (numba): the mean NLL of desired points
under Gaussian mixtures (batched over configurations, for the sweep and the reported NLL) and,
for one mixture, its gradient with respect to the mixture's parameters in closed form.

The loops fuse the points x components work that numpy spent most of a solve on, in blocks of
points whose loops vectorise (the exponential is :func:`tdcr_mdn.mdn.fast_network._exp64`); the
network's part of the chain rule is :class:`tdcr_mdn.mdn.fast_network.FastNetwork` (or torch's
autograd on the reference path).
"""

from __future__ import annotations

import numpy as np
from numba import njit

# compiled into these kernels: numba's cache (cache=True) does not notice a change to it in
# fast_network.py, so delete src/tdcr_mdn/ik/__pycache__/mixture.* after editing _exp64
from tdcr_mdn.mdn.fast_network import _exp64
from tdcr_mdn.mdn.nll import LOG_2PI

# points per block of the loops below: their (K, block) scratch stays in the L1/L2 cache
BLOCK = 256
# reassociation for the reductions over points (they vectorise), no assumption about infinity
_MIXTURE_MATH = {"reassoc", "nsz", "contract", "arcp"}


@njit(cache=True)
def _log_normalisers(log_w, u):
    """log w_k + log det Ubar_k - (3/2) log(2 pi) per component (K,): the constant part of
    log w_k N(x | mu_k, Sigma_k) (:mod:`tdcr_mdn.mdn.model`)."""
    return log_w + u[:, 0] + u[:, 1] + u[:, 2] - 1.5 * LOG_2PI


@njit(cache=True, fastmath=_MIXTURE_MATH, error_model="numpy", boundscheck=False)
def _block_responsibilities(xs, first, n, log_norm, means, u, diag, joint, peak, summed, bits):
    """For the points first .. first + n of xs (3, P) (coordinates in rows, so that the loops
    over points vectorise) and one mixture: joint[k, i] <- w_k N(x_i | mu_k, Sigma_k) /
    exp(peak_i), peak_i = max_k log w_k N(x_i | ...), summed_i = sum_k joint[k, i], as
    :func:`tdcr_mdn.mdn.model.component_log_density` computes it in log space."""
    x, y, z = xs[0, first : first + n], xs[1, first : first + n], xs[2, first : first + n]
    for k in range(log_norm.size):
        row = joint[k, :n]
        mx, my, mz = means[k, 0], means[k, 1], means[k, 2]
        a, b, c = u[k, 3], u[k, 4], u[k, 5]
        d0, d1, d2, norm = diag[k, 0], diag[k, 1], diag[k, 2], log_norm[k]
        for i in range(n):
            e0, e1, e2 = x[i] - mx, y[i] - my, z[i] - mz
            r0 = d0 * e0 + a * e1 + b * e2
            r1 = d1 * e1 + c * e2
            r2 = d2 * e2
            row[i] = norm - 0.5 * (r0 * r0 + r1 * r1 + r2 * r2)
    peak[:n] = joint[0, :n]
    for k in range(1, log_norm.size):
        for i in range(n):
            peak[i] = max(peak[i], joint[k, i])
    summed[:n] = 0.0
    for k in range(log_norm.size):
        row = joint[k, :n]
        for i in range(n):
            row[i] -= peak[i]
        _exp64(row, row, bits[:n])
        for i in range(n):
            summed[i] += row[i]


@njit(cache=True, fastmath=_MIXTURE_MATH, error_model="numpy", boundscheck=False)
def _mixture_mean_nll(points, weights, log_w, means, u, out):
    """out[b] <- -(1/P) sum_p v_p log p(x_p | mixture b), nats per point in the frame of the
    parameters: points (P, 3) with weights v (P,) of mean 1 (ones: the plain mean NLL), log
    weights (B, K), means (B, K, 3), U (B, K, 6), float64."""
    n_points, n_components = points.shape[0], log_w.shape[1]
    xs = np.ascontiguousarray(points.T)
    joint, bits = np.empty((n_components, BLOCK)), np.empty(BLOCK, dtype=np.int64)
    peak, summed = np.empty(BLOCK), np.empty(BLOCK)
    for b in range(log_w.shape[0]):
        diag = np.exp(u[b, :, 0:3])
        log_norm = _log_normalisers(log_w[b], u[b])
        total = 0.0
        for first in range(0, n_points, BLOCK):
            n = min(BLOCK, n_points - first)
            _block_responsibilities(
                xs, first, n, log_norm, means[b], u[b], diag, joint, peak, summed, bits
            )
            for i in range(n):
                total += weights[first + i] * (np.log(summed[i]) + peak[i])
        out[b] = -total / n_points


@njit(cache=True, fastmath=_MIXTURE_MATH, error_model="numpy", boundscheck=False)
def _mixture_mean_nll_gradient(points, weights, log_w, means, u, g_log_w, g_means, g_u):
    """The mean NLL of points (P, 3), weighted by v (P,) as :func:`_mixture_mean_nll`, under
    one mixture (log weights (K,), means (K, 3), U (K, 6); float64), returned, and its
    gradient with respect to each parameter, written into g_log_w, g_means and g_u. With
    responsibilities gamma_pk, d_pk = x_p - mu_k, r_pk = Ubar_k d_pk and w_pk = -v_p gamma_pk
    / P: dL/dlog w_k = sum_p w_pk; dL/dmu_k = Ubar_k^T sum_p w_pk r_pk; dL/dUbar_k = -sum_p
    w_pk r_pk d_pk^T (upper triangle), which reaches U_jj through exp, beside the
    log-determinant's sum_p w_pk."""
    n_points, n_components = points.shape[0], log_w.shape[0]
    xs = np.ascontiguousarray(points.T)
    diag = np.exp(u[:, 0:3])
    log_norm = _log_normalisers(log_w, u)
    joint, bits = np.empty((n_components, BLOCK)), np.empty(BLOCK, dtype=np.int64)
    peak, summed = np.empty(BLOCK), np.empty(BLOCK)
    wr = np.zeros((n_components, 3))  # sum_p w_pk r_pk
    # sum_p w_pk r_pk,i d_pk,j for the entries (0,0) (1,1) (2,2) (0,1) (0,2) (1,2) of Ubar
    wrd = np.zeros((n_components, 6))
    g_log_w[:] = 0.0
    total = 0.0
    for first in range(0, n_points, BLOCK):
        n = min(BLOCK, n_points - first)
        _block_responsibilities(xs, first, n, log_norm, means, u, diag, joint, peak, summed, bits)
        v = weights[first : first + n]
        for i in range(n):
            total += v[i] * (np.log(summed[i]) + peak[i])
            summed[i] = -v[i] / (summed[i] * n_points)  # the scale of w_pk = gamma_pk * it
        x, y, z = xs[0, first : first + n], xs[1, first : first + n], xs[2, first : first + n]
        for k in range(n_components):
            row = joint[k, :n]
            mx, my, mz = means[k, 0], means[k, 1], means[k, 2]
            a, b, c = u[k, 3], u[k, 4], u[k, 5]
            d0, d1, d2 = diag[k, 0], diag[k, 1], diag[k, 2]
            sw = s0 = s1 = s2 = s00 = s11 = s22 = s01 = s02 = s12 = 0.0
            for i in range(n):
                e0, e1, e2 = x[i] - mx, y[i] - my, z[i] - mz
                w = row[i] * summed[i]
                w0 = w * (d0 * e0 + a * e1 + b * e2)
                w1 = w * (d1 * e1 + c * e2)
                w2 = w * (d2 * e2)
                sw += w
                s0 += w0
                s1 += w1
                s2 += w2
                s00 += w0 * e0
                s11 += w1 * e1
                s22 += w2 * e2
                s01 += w0 * e1
                s02 += w0 * e2
                s12 += w1 * e2
            g_log_w[k] += sw
            wr[k, 0] += s0
            wr[k, 1] += s1
            wr[k, 2] += s2
            wrd[k, 0] += s00
            wrd[k, 1] += s11
            wrd[k, 2] += s22
            wrd[k, 3] += s01
            wrd[k, 4] += s02
            wrd[k, 5] += s12
    for k in range(n_components):
        g_means[k, 0] = diag[k, 0] * wr[k, 0]
        g_means[k, 1] = u[k, 3] * wr[k, 0] + diag[k, 1] * wr[k, 1]
        g_means[k, 2] = u[k, 4] * wr[k, 0] + u[k, 5] * wr[k, 1] + diag[k, 2] * wr[k, 2]
        for j in range(3):
            g_u[k, j] = g_log_w[k] - diag[k, j] * wrd[k, j]
        for j in range(3, 6):
            g_u[k, j] = -wrd[k, j]
    return -total / n_points
