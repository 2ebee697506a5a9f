"""Timing of kinematic models: per-call statistics, input sets, and the machine they ran on.

Shared by the benchmarks (``benchmarks/``) and the timing stage: inputs drawn uniformly inside
the tendon limits, paths of nearby configurations for warm-started solvers, per-call wall times
with warm-up excluded, and a record of the CPU and library versions beside every figure.
"""

from __future__ import annotations

import gc
import os
import platform
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class CallTimes:
    """Wall time per call, in milliseconds."""

    count: int
    mean_ms: float
    median_ms: float
    p05_ms: float
    p95_ms: float
    max_ms: float

    @classmethod
    def from_seconds(cls, seconds: np.ndarray) -> CallTimes:
        ms = np.asarray(seconds, dtype=float) * 1e3
        return cls(
            count=int(ms.size),
            mean_ms=float(ms.mean()),
            median_ms=float(np.median(ms)),
            p05_ms=float(np.percentile(ms, 5)),
            p95_ms=float(np.percentile(ms, 95)),
            max_ms=float(ms.max()),
        )

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def time_calls(
    function: Callable[[Any], Any],
    inputs: Iterable[Any],
    warmup: int = 100,
    keep: Callable[[Any], Any] | None = None,
) -> tuple[CallTimes, list[Any]]:
    """Call ``function`` on each input, timing each call; the first ``warmup`` calls are not
    counted. Returns the statistics and ``keep(result)`` for every call (warm-up included;
    an empty list without ``keep``). The garbage collector is off while timing, as in timeit.
    """
    clock = time.perf_counter
    seconds = []
    results = []
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        for k, item in enumerate(inputs):
            start = clock()
            result = function(item)
            elapsed = clock() - start
            if keep is not None:
                results.append(keep(result))
            if k >= warmup:
                seconds.append(elapsed)
    finally:
        if gc_was_enabled:
            gc.enable()
    if not seconds:
        raise ValueError(f"no timed calls: {len(results)} inputs, {warmup} warm-up calls")
    return CallTimes.from_seconds(np.array(seconds)), results


def uniform_configurations(limits: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, M) configurations drawn uniformly inside limits (M, 2)."""
    limits = np.asarray(limits, dtype=float)
    return rng.uniform(limits[:, 0], limits[:, 1], size=(count, limits.shape[0]))


def configuration_path(
    limits: np.ndarray, count: int, max_step: float, rng: np.random.Generator
) -> np.ndarray:
    """(count, M) configurations along straight lines between random waypoints inside limits,
    consecutive ones at most ``max_step`` apart in every coordinate (a smooth motion)."""
    points = [uniform_configurations(limits, 1, rng)[0]]
    total = 1
    while total < count:
        start, end = points[-1], uniform_configurations(limits, 1, rng)[0]
        steps = max(1, int(np.ceil(np.abs(end - start).max() / max_step)))
        segment = start + (end - start) * (np.arange(1, steps + 1)[:, None] / steps)
        points.extend(segment)
        total += steps
    return np.array(points[:count])


def pin_to_one_core() -> int | None:
    """Pin this process to one CPU (the last one allowed) and return it; None if unsupported."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    cpu = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu


def machine_info() -> dict[str, Any]:
    """CPU model, core count and library versions, to be stored with timing figures."""
    import numba
    import scipy

    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    info: dict[str, Any] = {
        "cpu": cpu,
        "logical_cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
    }
    if hasattr(os, "sched_getaffinity"):
        info["cores_used"] = sorted(os.sched_getaffinity(0))
    return info


COSSERAT_TARGETS_MS = {"tension": 0.066, "displacement_warm": 1.0, "displacement_cold": 3.0}


def benchmark_cosserat(
    robot: str, samples: int = 10_000, warmup: int = 200, path_step: float = 0.0005, seed: int = 0
) -> dict[str, Any]:
    """Per-call times of the Cosserat rod model on one core, against the issue's targets.

    tension: random tensions in [0, max_tension]; displacement_cold: random displacements
    inside the limits, each solved from scratch; displacement_warm: a path of configurations at
    most ``path_step`` (m) apart per tendon, each warm-started from the previous solution.
    The anchor: the paper's C++/Eigen baseline runs tension -> shape in 0.066 ms median on the
    project's reference machine (the paper reports 0.39 ms mean on its own).
    """
    from tdcr_mdn.robot import CosseratRod, load_robot_spec

    cpu = pin_to_one_core()
    spec = load_robot_spec(robot)
    rod = CosseratRod(spec)
    rng = np.random.default_rng(seed)
    n = samples + warmup
    tension_limits = np.column_stack([np.zeros(spec.n_tendons), spec.max_tensions])
    tensions = uniform_configurations(tension_limits, n, rng)
    cold = uniform_configurations(spec.displacement_limits, n, rng)
    path = configuration_path(spec.displacement_limits, n, path_step, rng)

    def summary(shape):
        return shape.iterations, bool(np.any(shape.tensions >= spec.max_tensions))

    previous = [None]

    def warm(q):
        previous[0] = rod.solve_displacements(q, warm_start=previous[0])
        return previous[0]

    times = {}
    times["tension"], _ = time_calls(rod.solve_tensions, tensions, warmup)
    times["displacement_cold"], cold_runs = time_calls(
        rod.solve_displacements, cold, warmup, keep=summary
    )
    times["displacement_warm"], warm_runs = time_calls(warm, path, warmup, keep=summary)
    cold_runs, warm_runs = np.array(cold_runs, dtype=float), np.array(warm_runs, dtype=float)
    return {
        "robot": str(robot),
        "samples": samples,
        "warmup": warmup,
        "seed": seed,
        "path_step_m": path_step,
        "pinned_cpu": cpu,
        "machine": machine_info(),
        "per_call": {key: value.to_dict() for key, value in times.items()},
        "targets_median_ms": COSSERAT_TARGETS_MS,
        "meets_targets": {
            key: times[key].median_ms <= target for key, target in COSSERAT_TARGETS_MS.items()
        },
        "ratio_to_paper_baseline_tension": 0.066 / times["tension"].median_ms,
        "mean_iterations": {
            "displacement_cold": float(cold_runs[:, 0].mean()),
            "displacement_warm": float(warm_runs[:, 0].mean()),
        },
        "fraction_with_a_tendon_at_max_tension": {
            "displacement_cold": float(cold_runs[:, 1].mean()),
            "displacement_warm": float(warm_runs[:, 1].mean()),
        },
    }


def format_cosserat_benchmark(report: dict[str, Any]) -> str:
    """A plain-text table of a :func:`benchmark_cosserat` report."""
    lines = [f"{'solve':<20} {'median ms':>10} {'mean ms':>10} {'p95 ms':>10} {'target':>8}"]
    for key, stats in report["per_call"].items():
        verdict = "ok" if report["meets_targets"][key] else "MISSED"
        lines.append(
            f"{key:<20} {stats['median_ms']:>10.4f} {stats['mean_ms']:>10.4f} "
            f"{stats['p95_ms']:>10.4f} {report['targets_median_ms'][key]:>8} {verdict}"
        )
    lines.append(f"machine: {report['machine']['cpu']}, pinned to CPU {report['pinned_cpu']}")
    return "\n".join(lines)
