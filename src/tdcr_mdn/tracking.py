"""Experiment tracking with MLflow, shared by parallel Snakemake jobs.

The store needs no server by default (``sqlite:///results/mlflow.db``, artifacts under
``results/mlflow-artifacts``); the config key ``mlflow.tracking_uri`` or the environment's
``MLFLOW_TRACKING_URI`` (which wins) points it at a tracking server instead. The store and
the experiment are created once, before the jobs fan out (rule mlflow_parent); every call that
writes is retried with backoff, since SQLite answers "database is locked" while another job
writes. Runs are addressed by id through MlflowClient, never through the process-global active
run, so a child run in one process can name its parent made in another.

A run's status tells the truth: RUNNING while its job (or for the parent, an invocation)
works, then FINISHED, FAILED or KILLED (:meth:`Tracker.running`). A child run carries its
job's host, pid and process start time, so a later invocation can tell a child whose job was
killed outright (SIGKILL) from one still working (:meth:`Tracker.mark_stale_children`), and a
retrained model replaces its earlier run instead of adding a second one of the same name
(:meth:`Tracker.start_child`).
"""

from __future__ import annotations

import contextlib
import os
import random
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

from tdcr_mdn.workflow import process_start

T = TypeVar("T")
DEFAULT_URI = "sqlite:///results/mlflow.db"
PARENT_TAG = "mlflow.parentRunId"
HOST_TAG, PID_TAG, PID_START_TAG = "tdcr_mdn.host", "tdcr_mdn.pid", "tdcr_mdn.pid_start"
STATUSES = ("RUNNING", "FINISHED", "FAILED", "KILLED")


def job_identity(pid: int | None = None) -> dict[str, str]:
    """Tags naming the process ``pid`` (default: this one): host, pid, start time."""
    pid = os.getpid() if pid is None else pid
    return {HOST_TAG: socket.gethostname(), PID_TAG: str(pid), PID_START_TAG: process_start(pid)}


def job_alive(tags: dict[str, str]) -> bool:
    """Whether the process that a run's :func:`job_identity` tags name still lives. A run
    without them, or made on another host (which this host cannot see), counts as not alive."""
    if tags.get(HOST_TAG) != socket.gethostname() or not tags.get(PID_TAG, "").isdigit():
        return False
    return process_start(int(tags[PID_TAG])) == tags.get(PID_START_TAG)


def tracking_uri(configured: str | None) -> str:
    """MLFLOW_TRACKING_URI if set, else the configured URI, else the local SQLite store. A
    relative sqlite path is made absolute (jobs may run in other folders)."""
    uri = os.environ.get("MLFLOW_TRACKING_URI") or configured or DEFAULT_URI
    prefix = "sqlite:///"
    if uri.startswith(prefix) and not uri[len(prefix) :].startswith("/"):
        path = Path(uri[len(prefix) :]).resolve()
        path.parent.mkdir(parents=True, exist_ok=True)
        uri = prefix + str(path)
    return uri


def _transient(error: Exception) -> bool:
    text = str(error).lower()
    return any(
        s in text
        for s in (
            "database is locked",
            "database table is locked",
            "unique constraint failed",
            "disk i/o error",
            "busy",
        )
    )


def retry(call: Callable[..., T], *args: Any, attempts: int = 12, **kwargs: Any) -> T:
    """call(*args, **kwargs), retried with exponential backoff on SQLite lock errors."""
    delay = 0.05
    for attempt in range(attempts):
        try:
            return call(*args, **kwargs)
        except Exception as error:
            if attempt == attempts - 1 or not _transient(error):
                raise
            time.sleep(delay * (1 + random.random()))
            delay = min(delay * 2, 2.0)
    raise AssertionError("unreachable")


class Tracker:
    """One experiment of one tracking store."""

    def __init__(self, uri: str, experiment: str, artifact_root: str | Path | None = None):
        from mlflow.tracking import MlflowClient

        self.uri = uri
        self.client = MlflowClient(tracking_uri=uri)
        found = retry(self.client.get_experiment_by_name, experiment)
        if found is None:
            location = None
            if artifact_root is not None and uri.startswith("sqlite:"):
                location = Path(artifact_root).resolve().as_uri()
            try:
                self.experiment_id = retry(
                    self.client.create_experiment, experiment, artifact_location=location
                )
            except Exception:
                self.experiment_id = retry(
                    self.client.get_experiment_by_name, experiment
                ).experiment_id
        else:
            self.experiment_id = found.experiment_id

    def start_run(
        self, name: str, parent_run_id: str | None = None, tags: dict[str, str] | None = None
    ) -> str:
        all_tags = {"mlflow.runName": name, **(tags or {})}
        if parent_run_id:
            all_tags[PARENT_TAG] = parent_run_id
        run = retry(self.client.create_run, self.experiment_id, tags=all_tags, run_name=name)
        return run.info.run_id

    def log_params(self, run_id: str, params: dict[str, Any]) -> None:
        from mlflow.entities import Param

        retry(
            self.client.log_batch,
            run_id,
            params=[Param(str(k), str(v)[:6000]) for k, v in params.items()],
        )

    def log_metrics(self, run_id: str, metrics: dict[str, float], step: int | None = None) -> None:
        from mlflow.entities import Metric

        stamp = int(time.time() * 1000)
        retry(
            self.client.log_batch,
            run_id,
            metrics=[Metric(k, float(v), stamp, step or 0) for k, v in metrics.items()],
        )

    def log_artifact(self, run_id: str, path: str | Path, folder: str | None = None) -> None:
        retry(self.client.log_artifact, run_id, str(path), folder)

    def set_tag(self, run_id: str, key: str, value: str) -> None:
        retry(self.client.set_tag, run_id, key, value)

    def finish(self, run_id: str, status: str = "FINISHED") -> None:
        retry(self.client.set_terminated, run_id, status)

    def status(self, run_id: str) -> str:
        """The run's status: RUNNING, FINISHED, FAILED or KILLED (or SCHEDULED)."""
        return retry(self.client.get_run, run_id).info.status

    def set_status(self, run_id: str, status: str) -> None:
        """RUNNING again (an invocation continues the run), or ended with ``status``."""
        if status not in STATUSES:
            raise ValueError(f"run status {status!r}: not one of {', '.join(STATUSES)}")
        if status == "RUNNING":
            retry(self.client.update_run, run_id, status)
        else:
            self.finish(run_id, status)

    def children(self, parent_run_id: str) -> list[Any]:
        """The parent's child runs that are listed (not deleted), oldest first."""
        runs = retry(
            self.client.search_runs,
            [self.experiment_id],
            filter_string=f"tags.`{PARENT_TAG}` = '{parent_run_id}'",
            max_results=50_000,
            order_by=["attributes.start_time ASC"],
        )
        return list(runs)

    def start_child(self, name: str, parent_run_id: str, tags: dict[str, str] | None = None) -> str:
        """A new child run ``name`` of the parent, tagged with this job's identity. An earlier
        child of the same name (a model trained again) is ended KILLED if it was RUNNING, and
        deleted, so the experiment lists one run per name."""
        for run in self.children(parent_run_id):
            if run.info.run_name == name:
                if run.info.status == "RUNNING":
                    self.finish(run.info.run_id, "KILLED")
                retry(self.client.delete_run, run.info.run_id)
        return self.start_run(name, parent_run_id, {**(tags or {}), **job_identity()})

    def mark_stale_children(self, parent_run_id: str) -> list[str]:
        """Children still RUNNING whose job no longer lives (killed with SIGKILL, say) are
        ended KILLED; returns their names."""
        stale = [
            run
            for run in self.children(parent_run_id)
            if run.info.status == "RUNNING" and not job_alive(run.data.tags)
        ]
        for run in stale:
            self.finish(run.info.run_id, "KILLED")
        return [run.info.run_name for run in stale]

    @contextlib.contextmanager
    def running(self, run_id: str) -> Iterator[str]:
        """The block is the run's work: FINISHED when it completes, KILLED when an interrupt
        (KeyboardInterrupt, workflow.Interrupted) stops it, FAILED on any other error."""
        try:
            yield run_id
        except KeyboardInterrupt:
            self.finish(run_id, "KILLED")
            raise
        except BaseException:
            self.finish(run_id, "FAILED")
            raise
        self.finish(run_id)
