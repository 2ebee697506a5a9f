"""Glue for the thin scripts that Snakemake rules run (``scripts/*.py``).

:func:`job_log` sends the job's output and Python logging to the rule's log file and turns a
:class:`TdcrError` into one line on the console and in the log, with a non-zero exit.
"""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import Iterator
from typing import Any

from tdcr_mdn.errors import TdcrError


@contextlib.contextmanager
def job_log(snakemake: Any) -> Iterator[logging.Logger]:
    """Context for a script's body: yields a logger that writes to the job's log."""
    name = getattr(snakemake, "rule", "job")
    log_path = snakemake.log[0] if len(snakemake.log) else None
    handle = open(log_path, "w") if log_path else sys.stderr
    logger = logging.getLogger(f"tdcr_mdn.{name}")
    logger.handlers[:] = [logging.StreamHandler(handle)]
    logger.handlers[0].setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    logger.setLevel(logging.INFO)
    logger.propagate = False
    try:
        with contextlib.redirect_stdout(handle), contextlib.redirect_stderr(handle):
            yield logger
    except TdcrError as error:
        logger.error("%s", error)
        raise SystemExit(f"{name}: {error}") from None
    finally:
        if handle is not sys.stderr:
            handle.close()
