"""Experiment tracking with MLflow, shared by parallel Snakemake jobs.

The store needs no server by default (``sqlite:///results/mlflow.db``, artifacts under
``results/mlflow-artifacts``); the config key ``mlflow.tracking_uri`` or the environment's
``MLFLOW_TRACKING_URI`` (which wins) points it at a tracking server instead. The store and
the experiment are created once, before the jobs fan out (rule mlflow_parent); every call that
writes is retried with backoff, since SQLite answers "database is locked" while another job
writes. Runs are addressed by id through MlflowClient, never through the process-global active
run, so a child run in one process can name its parent made in another.
"""

from __future__ import annotations

import os
import random
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")
DEFAULT_URI = "sqlite:///results/mlflow.db"
PARENT_TAG = "mlflow.parentRunId"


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
