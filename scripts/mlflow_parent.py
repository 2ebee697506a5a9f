"""Rule mlflow_parent: the tracking store, the experiment (tagged a model-development one, so
the MLflow UI opens on its runs) and the sweep's parent run, with the git commit it ran and
the whole config (params by section, and config.yaml as an artifact)."""

import json
import tempfile
from pathlib import Path

import yaml

from tdcr_mdn.tracking import Tracker, git_commit, source_tags, tracking_uri
from tdcr_mdn.workflow import StageJob

with StageJob(snakemake) as job:
    section = job.params.mlflow
    uri = tracking_uri(section["tracking_uri"])
    tracker = Tracker(
        uri, section["experiment"], artifact_root=Path("results/mlflow-artifacts").resolve()
    )
    tracker.set_experiment_kind()
    commit = git_commit(snakemake.scriptdir)
    run_id = tracker.start_run(
        "reproduction", tags={"tdcr_mdn.kind": "reproduction", **source_tags(commit)}
    )
    # the config, read here (not a rule parameter: any change would remake the parent run)
    config = json.loads(json.dumps(dict(snakemake.config), default=str))
    tracker.log_params(
        run_id,
        {
            f"{name}.{key}": value
            for name, values in config.items()
            if isinstance(values, dict)
            for key, value in values.items()
        }
        | {name: value for name, value in config.items() if not isinstance(value, dict)},
    )
    with tempfile.TemporaryDirectory() as folder:
        written = Path(folder) / "config.yaml"
        written.write_text(yaml.safe_dump(config, sort_keys=False))
        tracker.log_artifact(run_id, written)
    job.log.info(
        "tracking %s, experiment %s, new parent run %s (commit %s)",
        uri,
        tracker.experiment_id,
        run_id,
        commit or "none: not a git checkout",
    )
    job.write_json(
        job.output.parent,
        {
            "tracking_uri": uri,
            "experiment": section["experiment"],
            "experiment_id": tracker.experiment_id,
            "parent_run_id": run_id,
            "git_commit": commit,
        },
    )
