"""Glue between Snakemake and the library.

- :mod:`~tdcr_mdn.workflow.job`: the context of every thin script (``scripts/*.py``):
  :class:`StageJob` (the rule's files, JSON in and out, atomic writes, metrics and artifacts on
  the MLflow parent run) around :func:`job_log` (the job's output and Python logging go to the
  rule's log file; a failure ends up there, a :class:`TdcrError` or an ``OSError`` as one line,
  anything else with its traceback, and as one line on the console);
- :mod:`~tdcr_mdn.workflow.processes`: SIGTERM and SIGINT raise :class:`Interrupted`; a watchdog
  ends a job when the Snakemake process that runs it is gone;
- :mod:`~tdcr_mdn.workflow.hooks`: the Snakefile's onstart, onsuccess and onerror, which keep the
  MLflow parent run's status true;
- :mod:`~tdcr_mdn.workflow.launch`: ``python -m tdcr_mdn.workflow SNAKEMAKE_ARGS``,
  ``./reproduce.sh``'s launcher (one run at a time per working directory, a hard-killed run's
  stale lock and runs cleaned up).

The public names are re-exported here: ``from tdcr_mdn.workflow import StageJob``.
"""

from tdcr_mdn.workflow.hooks import (
    PARENT_RUN_FILE,
    check_tracking,
    on_error,
    on_start,
    on_success,
    parent_run,
)
from tdcr_mdn.workflow.job import StageJob, job_log, os_error_line
from tdcr_mdn.workflow.launch import (
    hold_folder,
    launch,
    main,
    recover,
    stale_locks,
    working_directory,
)
from tdcr_mdn.workflow.processes import (
    GRACE_SECONDS,
    WATCH_SECONDS,
    Interrupted,
    interrupts_raise,
    job_processes_in,
    process_start,
    snakemake_ancestor,
    snakemake_processes_in,
    snakemake_watchdog,
)

__all__ = [
    "GRACE_SECONDS",
    "PARENT_RUN_FILE",
    "WATCH_SECONDS",
    "Interrupted",
    "StageJob",
    "check_tracking",
    "hold_folder",
    "interrupts_raise",
    "job_log",
    "job_processes_in",
    "launch",
    "main",
    "on_error",
    "on_start",
    "on_success",
    "os_error_line",
    "parent_run",
    "process_start",
    "recover",
    "snakemake_ancestor",
    "snakemake_processes_in",
    "snakemake_watchdog",
    "stale_locks",
    "working_directory",
]
