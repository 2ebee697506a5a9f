"""Tracking: many processes writing one SQLite MLflow store at once, parent and child runs."""

from __future__ import annotations

import subprocess
import sys

from mlflow.tracking import MlflowClient

from tdcr_mdn.tracking import Tracker, tracking_uri

CHILD = """
import sys
from tdcr_mdn.tracking import Tracker
uri, parent, name = sys.argv[1:4]
tracker = Tracker(uri, "concurrency")
run = tracker.start_run(name, parent_run_id=parent)
for step in range(40):
    tracker.log_metrics(run, {"loss": 1.0 / (step + 1), "other": step}, step=step)
tracker.log_params(run, {"name": name})
tracker.finish(run)
"""


def test_parallel_jobs_share_one_sqlite_store(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.chdir(tmp_path)
    uri = tracking_uri(None)  # the default: sqlite:///results/mlflow.db, made absolute
    assert uri == f"sqlite:///{tmp_path / 'results' / 'mlflow.db'}"
    tracker = Tracker(uri, "concurrency", artifact_root=tmp_path / "artifacts")
    parent = tracker.start_run("sweep")
    jobs = [
        subprocess.Popen(
            [sys.executable, "-c", CHILD, uri, parent, f"job{i}"], stderr=subprocess.PIPE, text=True
        )
        for i in range(5)
    ]
    for job in jobs:
        _, err = job.communicate(timeout=300)
        assert job.returncode == 0, err[-2000:]
    client = MlflowClient(tracking_uri=uri)
    runs = client.search_runs([tracker.experiment_id])
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == parent]
    assert sorted(r.info.run_name for r in children) == [f"job{i}" for i in range(5)]
    for run in children:
        assert run.info.status == "FINISHED"
        assert len(client.get_metric_history(run.info.run_id, "loss")) == 40


def test_the_environment_overrides_the_configured_uri(monkeypatch):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:5999")
    assert tracking_uri("sqlite:///elsewhere.db") == "http://127.0.0.1:5999"
    monkeypatch.delenv("MLFLOW_TRACKING_URI")
    assert tracking_uri("http://tracking:5000") == "http://tracking:5000"
