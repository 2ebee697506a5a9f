"""The bound on the probability of collision of a Gaussian mixture (Eq. 8-10), and its Monte
Carlo check.

For component i of a :class:`tdcr_mdn.mdn.gmm.GaussianMixture` (weight w_i, mean mu_i, precision
Sigma_i^-1 = Ubar_i^T Ubar_i) the mesh is moved into the component's whitened frame, E_i =
Ubar_i (E - mu_i) (Eq. 8), where the component is the standard normal. Patil et al.'s
construction then builds a convex region around the origin that no triangle enters: repeatedly
take the remaining triangle closest to the origin, add the half-space a^T p <= b tangent to the
ball through its closest point (a = p*/|p*|, b = |p*|; the whole triangle lies beyond it, by the
optimality of p*), and drop every triangle that lies wholly beyond some plane. By the union
bound the component leaves the region with probability at most sum_j (1 - Phi(b_j)) (Eq. 9).
Only triangles within a whitened distance ``radius`` of the origin can matter: the region
intersected with that ball is still free, and leaving the ball costs P(chi2_3 > radius^2), added
to the bound (1e-7 at the default 6). Components are weighted and summed (Eq. 9), and states
combine along a trajectory as 1 - prod(1 - p) (Eq. 10).

The construction runs compiled (numba): the closest point of every triangle is computed once
(the origin does not move), then the greedy pass tests the remaining triangles against each new
plane. A component whose mean is not in free space gets the bound 1 (the construction needs the
mean inside; the planner never keeps such states).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.stats import binomtest, chi2

from tdcr_mdn.errors import TdcrError
from tdcr_mdn.mdn.gmm import GaussianMixture
from tdcr_mdn.planning.environment import Environment

# Monte Carlo draws this many points at a time (about 200 bytes each while tested), and at most
# MAX_MONTE_CARLO_SAMPLES in all: its 95% interval is then +-1e-4 wide at worst, and the ray
# casting takes minutes (1.1 s per million points on a 2-core machine, a small mesh).
MONTE_CARLO_CHUNK = 2**18
MAX_MONTE_CARLO_SAMPLES = 10**8


@njit(cache=True, inline="always")
def _closest_to_origin(a, b, c):
    """The point of triangle (a, b, c) closest to the origin (Ericson, Real-Time Collision
    Detection, 5.1.5), as three floats."""
    abx, aby, abz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    acx, acy, acz = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    apx, apy, apz = -a[0], -a[1], -a[2]
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return a[0], a[1], a[2]
    bpx, bpy, bpz = -b[0], -b[1], -b[2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return b[0], b[1], b[2]
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return a[0] + v * abx, a[1] + v * aby, a[2] + v * abz
    cpx, cpy, cpz = -c[0], -c[1], -c[2]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return c[0], c[1], c[2]
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return a[0] + w * acx, a[1] + w * acy, a[2] + w * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return b[0] + w * (c[0] - b[0]), b[1] + w * (c[1] - b[1]), b[2] + w * (c[2] - b[2])
    denominator = 1.0 / (va + vb + vc)
    v = vb * denominator
    w = vc * denominator
    return a[0] + abx * v + acx * w, a[1] + aby * v + acy * w, a[2] + abz * v + acz * w


@njit(cache=True)
def _component_bound(vertices, triangles, mean, ubar, radius):
    """(sum_j (1 - Phi(b_j)), number of constraints) for one component; whitened triangles
    farther than ``radius`` are left out (the caller adds the chi-square tail)."""
    n_vertices = vertices.shape[0]
    white = np.empty((n_vertices, 3))
    for i in range(n_vertices):
        x = vertices[i, 0] - mean[0]
        y = vertices[i, 1] - mean[1]
        z = vertices[i, 2] - mean[2]
        white[i, 0] = ubar[0, 0] * x + ubar[0, 1] * y + ubar[0, 2] * z
        white[i, 1] = ubar[1, 1] * y + ubar[1, 2] * z
        white[i, 2] = ubar[2, 2] * z
    n_triangles = triangles.shape[0]
    near = np.empty(n_triangles, dtype=np.int64)
    distance = np.empty(n_triangles)
    closest = np.empty((n_triangles, 3))
    count = 0
    for t in range(n_triangles):
        px, py, pz = _closest_to_origin(
            white[triangles[t, 0]], white[triangles[t, 1]], white[triangles[t, 2]]
        )
        d = math.sqrt(px * px + py * py + pz * pz)
        if d <= radius:
            near[count] = t
            distance[count] = d
            closest[count, 0], closest[count, 1], closest[count, 2] = px, py, pz
            count += 1
    order = np.argsort(distance[:count])
    alive = np.ones(count, dtype=np.bool_)
    total = 0.0
    constraints = 0
    for rank in range(count):
        k = order[rank]
        if not alive[k]:
            continue
        b = distance[k]
        if b < 1e-12:  # the mean is on the surface
            return 1.0, constraints + 1
        ax, ay, az = closest[k, 0] / b, closest[k, 1] / b, closest[k, 2] / b
        total += 0.5 * math.erfc(b / math.sqrt(2.0))
        constraints += 1
        limit = b * (1.0 - 1e-9)
        for later in range(rank + 1, count):
            j = order[later]
            if not alive[j]:
                continue
            t = near[j]
            beyond = True
            for corner in range(3):
                v = white[triangles[t, corner]]
                if ax * v[0] + ay * v[1] + az * v[2] < limit:
                    beyond = False
                    break
            if beyond:
                alive[j] = False
    return total, constraints


def component_bounds(
    gmm: GaussianMixture, environment: Environment, radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per component: the bound on leaving free space (capped at 1; 1 where the mean is not in
    free space) and the number of half-space constraints."""
    inside = environment.in_free_space(gmm.means)
    tail = float(chi2.sf(radius * radius, 3))
    bounds = np.ones(len(gmm.weights))
    constraints = np.zeros(len(gmm.weights), dtype=np.int64)
    for i in np.flatnonzero(inside):
        total, constraints[i] = _component_bound(
            environment.vertices,
            environment.triangles,
            gmm.means[i],
            gmm.precision_factors[i],
            radius,
        )
        bounds[i] = min(1.0, total + tail)
    return bounds, constraints


def state_bound(
    gmm: GaussianMixture, environment: Environment, radius: float
) -> tuple[float, np.ndarray]:
    """Eq. 9: the bound on p(x not in free space) for one state, and the per-component terms
    w_i * bound_i."""
    bounds, _ = component_bounds(gmm, environment, radius)
    per_component = gmm.weights * bounds
    return float(min(1.0, per_component.sum())), per_component


def trajectory_bound(state_bounds: np.ndarray) -> float:
    """Eq. 10: 1 - prod(1 - p) over the states."""
    return float(1.0 - np.prod(1.0 - np.asarray(state_bounds, dtype=float)))


@dataclass(frozen=True)
class MonteCarlo:
    """An estimate with its confidence interval."""

    estimate: float
    low: float
    high: float
    samples: int

    def to_dict(self) -> dict[str, float]:
        return {
            "estimate": self.estimate,
            "low": self.low,
            "high": self.high,
            "samples": self.samples,
        }


def clopper_pearson(hits: int, n: int, alpha: float) -> tuple[float, float]:
    """The exact binomial (1 - alpha) confidence interval of a proportion (Clopper-Pearson, as
    scipy's binomtest gives it); it starts at 0 for no hits and ends at 1 for n of n. Its ends are
    roots found to 2e-12 (brentq's default): under 1e-4 of the narrowest interval that
    MAX_MONTE_CARLO_SAMPLES give (3.7e-8 wide at no hits)."""
    ci = binomtest(hits, n).proportion_ci(confidence_level=1.0 - alpha, method="exact")
    return float(ci.low), float(ci.high)


def monte_carlo_state(
    gmm: GaussianMixture,
    environment: Environment,
    samples: int,
    rng: np.random.Generator,
    alpha: float = 0.05,
) -> MonteCarlo:
    """The share of points drawn from the mixture that are not in free space; drawn and tested
    MONTE_CARLO_CHUNK at a time, so memory stays bounded whatever ``samples`` is (1 to
    MAX_MONTE_CARLO_SAMPLES)."""
    if isinstance(samples, bool) or not 1 <= samples <= MAX_MONTE_CARLO_SAMPLES:
        raise TdcrError(
            f"Monte Carlo samples: {samples} is not in [1, {MAX_MONTE_CARLO_SAMPLES:.0e}] "
            "(1e8 give an interval +-1e-4 wide, in minutes)"
        )
    outside = 0
    for first in range(0, samples, MONTE_CARLO_CHUNK):
        points = gmm.sample(min(MONTE_CARLO_CHUNK, samples - first), rng)
        outside += int((~environment.in_free_space(points)).sum())
    low, high = clopper_pearson(outside, samples, alpha)
    return MonteCarlo(outside / samples, low, high, samples)


def monte_carlo_trajectory(
    gmms: list[GaussianMixture],
    environment: Environment,
    samples_per_state: int,
    rng: np.random.Generator,
    confidence: float,
) -> tuple[MonteCarlo, list[MonteCarlo]]:
    """1 - prod(1 - p_s) from per-state estimates; the interval combines per-state
    Clopper-Pearson intervals at level alpha / N (Bonferroni), so it covers with probability
    at least ``confidence`` (the function is monotone in every p_s)."""
    alpha = (1.0 - confidence) / len(gmms)
    states = [monte_carlo_state(g, environment, samples_per_state, rng, alpha) for g in gmms]
    estimate = trajectory_bound([s.estimate for s in states])
    low = trajectory_bound([s.low for s in states])
    high = trajectory_bound([s.high for s in states])
    return MonteCarlo(estimate, low, high, samples_per_state * len(gmms)), states
