"""Forked worker processes for a stage's loop over independent cases (the IK's test cases, the
robot trials of a plan): :func:`fork_map`, the one way the library runs work in parallel inside
a job.

Fork, not spawn: a Snakemake script has no ``__main__`` guard (spawn would run it again in
every worker), and forked workers inherit what the caller built (compiled kernels, a model)
without pickling it. :class:`~concurrent.futures.ProcessPoolExecutor`, not
:class:`multiprocessing.pool.Pool`: the pool's ``terminate()``, which its ``with`` block calls,
can deadlock on idle workers (CPython gh-73945, gh-96995; it hung an IK job for an hour), while
the executor ends its workers with a sentinel each and joins them, and a worker that dies
raises :class:`~concurrent.futures.process.BrokenProcessPool` instead of hanging.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import TypeVar

Result = TypeVar("Result")


def fork_map(
    function: Callable[..., Result],
    *iterables: Iterable,
    workers: int,
    chunksize: int = 1,
) -> Iterator[Result]:
    """``map(function, *iterables)`` in ``workers`` forked processes (at least one), results in
    the order of the arguments as they become ready; ``chunksize`` arguments travel to a worker
    at once. The workers are ended and joined when the results are exhausted, the caller stops
    early, or a call raises (its exception is raised here)."""
    arguments = list(zip(*iterables, strict=True))
    if not arguments:
        return
    workers = max(1, min(workers, len(arguments)))
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork"))
    try:
        yield from pool.map(function, *zip(*arguments, strict=True), chunksize=chunksize)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
