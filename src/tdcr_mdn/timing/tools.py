"""Timing tools: per-call statistics, input sets, CPU pinning, interleaved timing, and the
machine the figures were measured on.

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
    chosen = pin_cpus(1)
    return chosen[0] if chosen else None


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


def pin_cpus(count: int) -> list[int]:
    """Restrict this process to ``count`` of the CPUs it may use (the last ones) and return
    them; the set it may use is remembered at import, so the call can widen it again."""
    if not hasattr(os, "sched_setaffinity"):
        return []
    chosen = ALLOWED_CPUS[-max(1, min(count, len(ALLOWED_CPUS))) :]
    os.sched_setaffinity(0, set(chosen))
    return chosen


ALLOWED_CPUS = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []


def interleaved_call_times(
    methods: dict[str, tuple[Callable[[Any], Any], Any]],
    block: int,
    warmup: int,
    on_round: Callable[[int, int], None] | None = None,
) -> dict[str, CallTimes]:
    """Per-call times of several methods, each with its own inputs (sequences of one length),
    timed ``block`` calls at a time in turn: round r calls every method on its inputs
    r*block ... (r+1)*block - 1. ``on_round(r, rounds)`` runs between rounds (untimed)."""
    lengths = {len(inputs) for _, inputs in methods.values()}
    if len(lengths) != 1:
        raise ValueError(f"inputs of different lengths: {sorted(lengths)}")
    n = lengths.pop()
    clock = time.perf_counter
    seconds = {name: np.empty(n) for name in methods}
    rounds = -(-n // block)
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        for r in range(rounds):
            for name, (function, inputs) in methods.items():
                out = seconds[name]
                for k in range(r * block, min(n, (r + 1) * block)):
                    item = inputs[k]
                    start = clock()
                    function(item)
                    out[k] = clock() - start
            if on_round is not None:
                on_round(r, rounds)
    finally:
        if gc_was_enabled:
            gc.enable()
    if n <= warmup:
        raise ValueError(f"no timed calls: {n} inputs, {warmup} warm-up calls")
    return {name: CallTimes.from_seconds(s[warmup:]) for name, s in seconds.items()}


def batched_seconds(function: Callable[[Any], Any], inputs: np.ndarray, batch: int) -> float:
    """Seconds per configuration of ``function`` over ``inputs`` in batches of ``batch``."""
    start = time.perf_counter()
    for i in range(0, len(inputs), batch):
        function(inputs[i : i + batch])
    return (time.perf_counter() - start) / len(inputs)
