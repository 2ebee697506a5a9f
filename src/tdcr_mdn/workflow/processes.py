"""The processes around a job: which Snakemake runs it, whether it still lives, and the
signals that stop it.

A job's watchdog (:func:`snakemake_watchdog`) ends the job when the Snakemake process that
runs it is gone (a hard-killed Snakemake leaves no job behind); :func:`interrupts_raise` turns
SIGTERM and SIGINT into :class:`Interrupted`. Processes are read from /proc (Linux).
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

WATCH_SECONDS = 1.0  # how often a job checks that its Snakemake is alive
GRACE_SECONDS = 10.0  # an orphaned job's time to unwind (mark its run KILLED) before it is ended
SCRIPT_FOLDER = "/.snakemake/scripts/"  # where Snakemake writes the script a job runs


class Interrupted(KeyboardInterrupt):
    """A job or a run stopped by a signal (SIGTERM, SIGINT) or by its Snakemake's death."""


def process_start(pid: int) -> str | None:
    """The start time of process ``pid`` (clock ticks since boot, from /proc), None when no
    such process lives. With the pid it names one process, even when pids are reused."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # the command name (field 2) may hold spaces and parentheses: split after its last ')'
    fields = stat[stat.rindex(")") + 2 :].split()
    return None if fields[0] == "Z" else fields[19]


def _parent_pid(pid: int) -> int | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(stat[stat.rindex(")") + 2 :].split()[1])


def _is_snakemake(pid: int) -> bool:
    """Whether ``pid`` runs Snakemake: ``snakemake ...``, ``python .../snakemake ...`` or
    ``python -m snakemake ...`` (a job's own command line only mentions .snakemake/scripts)."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return False
    names = [os.path.basename(a) for a in argv[:3]]
    if names[:1] == ["snakemake"]:
        return True
    return (
        len(names) >= 2
        and names[0].startswith("python")
        and (names[1] == "snakemake" or names[1:3] == ["-m", "snakemake"])
    )


def snakemake_ancestor(pid: int | None = None) -> int | None:
    """The nearest Snakemake process above ``pid`` (default: this one), None if none. Locally
    that is the Snakemake that started the job; under SLURM, the one inside the job's step."""
    current = _parent_pid(os.getpid() if pid is None else pid)
    while current and current > 1:
        if _is_snakemake(current):
            return current
        current = _parent_pid(current)
    return None


def _processes_in(folder: str | Path, wanted: Callable[[int, list[str]], bool]) -> list[int]:
    """The pids of processes (other than this one) working in ``folder`` for which
    ``wanted(pid, argv)`` holds."""
    target = Path(folder).resolve()
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cwd = Path(os.readlink(entry / "cwd"))
            argv = (entry / "cmdline").read_bytes().decode(errors="replace").split("\0")
        except OSError:
            continue
        if cwd == target and wanted(int(entry.name), argv):
            found.append(int(entry.name))
    return sorted(found)


def snakemake_processes_in(folder: str | Path) -> list[int]:
    """The pids of Snakemake processes (other than this one) working in ``folder``."""
    return _processes_in(folder, lambda pid, argv: _is_snakemake(pid))


def job_processes_in(folder: str | Path) -> list[int]:
    """The pids of job processes (Snakemake ``script:`` jobs, run from .snakemake/scripts/)
    working in ``folder``: orphans when no Snakemake works there."""
    return _processes_in(folder, lambda pid, argv: any(SCRIPT_FOLDER in a for a in argv[:3]))


def _descendants(pid: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            parent = _parent_pid(int(entry.name))
            if parent is not None:
                children.setdefault(parent, []).append(int(entry.name))
    found, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def _kill_quietly(pid: int, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.kill(pid, sig)


def _stacks() -> str:
    """The Python stack of every thread of this process but the calling one."""
    names = {thread.ident: thread.name for thread in threading.enumerate()}
    return "\n".join(
        f"thread {names.get(ident, ident)}:\n" + "".join(traceback.format_stack(frame)).rstrip()
        for ident, frame in sys._current_frames().items()
        if ident != threading.get_ident()
    )


def _watch_snakemake(pid: int, started: str, log: logging.Logger, done: threading.Event) -> None:
    """Daemon thread: once Snakemake ``pid`` is gone, interrupt this job (its context marks
    its run KILLED); end it and its workers if it has not ended after GRACE_SECONDS."""
    while process_start(pid) == started:
        if done.wait(WATCH_SECONDS):
            return
    # where the job was, for a job that outlived its Snakemake because it hung
    log.error(
        "snakemake (pid %d) is gone: ending this job; its threads were at\n%s", pid, _stacks()
    )
    workers = _descendants(os.getpid())
    for child in workers:
        _kill_quietly(child, signal.SIGTERM)
    os.kill(os.getpid(), signal.SIGTERM)
    if done.wait(GRACE_SECONDS):
        return
    for child in _descendants(os.getpid()) + workers:
        _kill_quietly(child, signal.SIGKILL)
    os._exit(128 + signal.SIGTERM)


def is_script_job(argv: list[str] | None = None) -> bool:
    """Whether this process (``argv``: its command line) runs a Snakemake ``script:`` job."""
    argv = sys.argv if argv is None else argv
    return any(SCRIPT_FOLDER in str(a) for a in argv[:1])


@contextlib.contextmanager
def snakemake_watchdog(log: logging.Logger) -> Iterator[int | None]:
    """Within the block, a daemon thread ends this process (SIGTERM, then after GRACE_SECONDS
    SIGKILL to its workers and exit) once the Snakemake process above it is gone. Yields that
    Snakemake's pid, None (and no watchdog) outside Snakemake. A script job whose Snakemake is
    gone already (killed while the job started: its imports take seconds) raises
    :class:`Interrupted` before the block, so it does no work."""
    pid = snakemake_ancestor()
    started = process_start(pid) if pid else None
    if not started:
        if is_script_job():
            log.error("snakemake is gone (killed as this job started): ending this job")
            raise Interrupted("its snakemake is gone")
        yield None
        return
    done = threading.Event()
    thread = threading.Thread(target=_watch_snakemake, args=(pid, started, log, done), daemon=True)
    thread.start()
    try:
        yield pid
    finally:
        done.set()


@contextlib.contextmanager
def interrupts_raise() -> Iterator[None]:
    """Within the block (main thread only), SIGTERM and SIGINT raise :class:`Interrupted`
    once; a second signal while unwinding is ignored, so the unwinding completes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    signals = (signal.SIGTERM, signal.SIGINT)
    before = {s: signal.getsignal(s) for s in signals}

    def handler(signum: int, frame: Any) -> None:
        for s in signals:
            signal.signal(s, signal.SIG_IGN)
        raise Interrupted(signal.Signals(signum).name)

    for s in signals:
        signal.signal(s, handler)
    try:
        yield
    finally:
        for s, previous in before.items():
            signal.signal(s, previous)
