"""Timing: the tools (:mod:`~tdcr_mdn.timing.tools`: per-call statistics, input sets, CPU
pinning, interleaved timing, the machine), the Cosserat rod benchmark
(:mod:`~tdcr_mdn.timing.cosserat`) and the timing stage (:mod:`~tdcr_mdn.timing.stage`:
:class:`TimingSettings`, :func:`run_timing`).

The public names are re-exported here: ``from tdcr_mdn.timing import time_calls``.
"""

from tdcr_mdn.timing.cosserat import (
    COSSERAT_TARGETS_MS,
    CPP_BASELINE_TENSION_MEDIAN_MS,
    benchmark_cosserat,
    format_cosserat_benchmark,
)
from tdcr_mdn.timing.stage import (
    PAPER_TIMING_MS,
    TimingOutputs,
    TimingSettings,
    format_timing,
    run_timing,
    sweep_labels,
    time_kinematics,
    timing_metrics,
    timing_table,
)

# the tools that the benchmarks and the tests use (the rest: tdcr_mdn.timing.tools)
from tdcr_mdn.timing.tools import (
    CallTimes,
    interleaved_call_times,
    machine_info,
    pin_cpus,
    pin_to_one_core,
    time_calls,
    uniform_configurations,
)

__all__ = [
    "COSSERAT_TARGETS_MS",
    "CPP_BASELINE_TENSION_MEDIAN_MS",
    "PAPER_TIMING_MS",
    "CallTimes",
    "TimingOutputs",
    "TimingSettings",
    "benchmark_cosserat",
    "format_cosserat_benchmark",
    "format_timing",
    "interleaved_call_times",
    "machine_info",
    "pin_cpus",
    "pin_to_one_core",
    "run_timing",
    "sweep_labels",
    "time_calls",
    "time_kinematics",
    "timing_metrics",
    "timing_table",
    "uniform_configurations",
]
