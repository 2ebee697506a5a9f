"""Rule mlflow_parent: the tracking store, the experiment and the sweep's parent run."""

from pathlib import Path

from tdcr_mdn.io import write_json
from tdcr_mdn.tracking import Tracker, tracking_uri
from tdcr_mdn.workflow import job_log

with job_log(snakemake) as log:
    section = snakemake.params.mlflow
    uri = tracking_uri(section["tracking_uri"])
    tracker = Tracker(
        uri, section["experiment"], artifact_root=Path("results/mlflow-artifacts").resolve()
    )
    run_id = tracker.start_run("reproduction", tags={"tdcr_mdn.kind": "reproduction"})
    tracker.log_params(run_id, {f"train.{k}": v for k, v in snakemake.params.train.items()})
    log.info("tracking %s, experiment %s, new parent run %s", uri, tracker.experiment_id, run_id)
    write_json(
        snakemake.output.parent,
        {
            "tracking_uri": uri,
            "experiment": section["experiment"],
            "experiment_id": tracker.experiment_id,
            "parent_run_id": run_id,
        },
    )
