"""fork_map: map's results in map's order from forked workers, a failure raised in the caller,
a dead worker an error rather than a hang, and no worker left behind, inside a job's signal
handlers as a stage runs it."""

from __future__ import annotations

import faulthandler
import os
from concurrent.futures.process import BrokenProcessPool

import pytest

from tdcr_mdn.parallel import fork_map
from tdcr_mdn.workflow import interrupts_raise, processes

HANG_S = 120  # a hang fails the test (and ends pytest) instead of stalling CI


@pytest.fixture(autouse=True)
def no_hang():
    faulthandler.dump_traceback_later(HANG_S, exit=True)
    yield
    faulthandler.cancel_dump_traceback_later()


def _children() -> set[int]:
    """This process's descendants, from the watchdog's /proc walk."""
    return set(processes._descendants(os.getpid()))


def _power(base: int, exponent: int) -> tuple[int, int]:
    return base**exponent, os.getpid()


def _fail_on_three(x: int) -> int:
    if x == 3:
        raise ValueError(f"case {x}")
    return x


def _die_on_two(x: int) -> int:
    if x == 2:
        os._exit(7)
    return x


@pytest.mark.parametrize("workers, chunksize", [(1, 1), (2, 1), (2, 4), (3, 2), (8, 1)])
def test_results_are_maps_in_its_order_from_other_processes(workers, chunksize):
    bases, exponents = range(11), [2] * 11
    before = _children()
    results = list(fork_map(_power, bases, exponents, workers=workers, chunksize=chunksize))
    assert [r[0] for r in results] == [b**2 for b in bases]
    pids = {r[1] for r in results}
    assert os.getpid() not in pids and len(pids) <= workers
    assert _children() == before  # every worker joined


def test_no_arguments_start_no_worker_and_unequal_lengths_are_refused():
    assert list(fork_map(_power, [], [], workers=2)) == []
    with pytest.raises(ValueError):
        list(fork_map(_power, [1, 2], [1], workers=2))


def test_a_failing_call_raises_in_the_caller_and_leaves_no_worker():
    before = _children()
    with pytest.raises(ValueError, match="case 3"):
        list(fork_map(_fail_on_three, range(8), workers=2))
    assert _children() == before


def test_a_dead_worker_is_an_error_not_a_hang():
    before = _children()
    with pytest.raises(BrokenProcessPool):
        list(fork_map(_die_on_two, range(6), workers=2))
    assert _children() == before


def test_a_caller_that_stops_early_ends_the_workers():
    before = _children()
    results = fork_map(_power, range(50), [3] * 50, workers=2)
    assert next(results)[0] == 0
    results.close()
    assert _children() == before


def test_many_short_maps_inside_a_jobs_signal_handlers_all_end():
    """As the IK stage runs it (a job's SIGTERM handler installed, several maps in a row): the
    pool this replaced hung in CI once in its exit after the last result."""
    before = _children()
    with interrupts_raise():
        for round_ in range(60):
            results = list(fork_map(_power, range(4), [round_ % 3] * 4, workers=2, chunksize=4))
            assert [r[0] for r in results] == [b ** (round_ % 3) for b in range(4)]
    assert _children() == before
