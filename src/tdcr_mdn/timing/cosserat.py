"""The Cosserat rod benchmark (rule benchmark_cosserat, ``benchmarks/cosserat_speed.py``):
per-call times of its three kinds of solve on one core, against COSSERAT_TARGETS_MS."""

from __future__ import annotations

from typing import Any

import numpy as np

from tdcr_mdn.timing.tools import (
    configuration_path,
    machine_info,
    pin_to_one_core,
    time_calls,
    uniform_configurations,
)

# quoted, not measured by any run of this project: the median per tension -> shape solve of a
# C++/Eigen solver of the paper's kind, from the project's issue 2 (docs/performance.md); the
# paper reports 0.39 ms mean on its own machine
CPP_BASELINE_TENSION_MEDIAN_MS = 0.066
COSSERAT_TARGETS_MS = {
    "tension": CPP_BASELINE_TENSION_MEDIAN_MS,
    "displacement_warm": 1.0,
    "displacement_cold": 3.0,
}


def benchmark_cosserat(
    robot: str, samples: int, warmup: int, path_step: float, seed: int
) -> dict[str, Any]:
    """Per-call times of the Cosserat rod model on one core, against COSSERAT_TARGETS_MS:
    ``samples`` timed solves of each kind after ``warmup`` (the config's benchmarks.cosserat).

    tension: random tensions in [0, max_tension]; displacement_cold: random displacements
    inside the limits, each solved from scratch; displacement_warm: a path of configurations at
    most ``path_step`` (m) apart per tendon, each warm-started from the previous solution.
    The anchor, quoted and not measured here: a C++/Eigen solver of the paper's kind runs
    tension -> shape in CPP_BASELINE_TENSION_MEDIAN_MS median (the paper reports 0.39 ms mean).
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
        # the quoted C++ median over this run's: > 1 where this solver is the slower
        "ratio_to_paper_baseline_tension": CPP_BASELINE_TENSION_MEDIAN_MS
        / times["tension"].median_ms,
        "cpp_baseline_tension_median_ms_quoted": CPP_BASELINE_TENSION_MEDIAN_MS,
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
