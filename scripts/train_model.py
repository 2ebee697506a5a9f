"""Rule train_model: one model of the sweep (a combination, K and seed), evaluated on the
validation split (which chooses K) and the test split, tracked as a child run of the sweep's
parent (FINISHED when the model is saved, FAILED if the job fails, KILLED if interrupted) that
holds the model as an MLflow pyfunc model (besides its plain files)."""

import os
import time

from tdcr_mdn.mdn.data import load_split
from tdcr_mdn.mdn.settings import TrainSettings
from tdcr_mdn.mdn.stage import run_train
from tdcr_mdn.mdn.trained import save_model
from tdcr_mdn.workflow import StageJob

with StageJob(snakemake) as job:
    k, combo, seed = int(job.wildcards.k), job.wildcards.combo, int(job.wildcards.seed)
    settings = TrainSettings.from_config(
        job.params.settings, seed, components=k, validation_seed=job.params.validation_seed
    )
    folder = os.path.dirname(job.input.metadata)
    data, metadata = load_split(folder, "train")
    test, _ = load_split(folder, "test")
    name = f"K{k}-seed{seed}" if combo == "default" else f"{combo} K{k}-seed{seed}"
    tags = {"tdcr_mdn.kind": "train", "combination": combo, "seed": str(seed)}
    with job.child_run(name, tags) as run_id:
        job.tracker.log_params(
            run_id, {**settings.__dict__, "combination": combo, "train_configurations": len(data)}
        )

        def on_epoch(epoch, train_nll, val_nll):
            job.track({"train_nll": train_nll, "val_nll": val_nll}, step=epoch, run_id=run_id)

        outputs = run_train(
            settings,
            combo,
            data,
            test,
            metadata,
            job.params.collapse_threshold,
            job.params.duplicate_overlap,
            on_epoch,
            threads=job.threads,
            log=job.log,
        )
        model_folder = os.path.dirname(job.output.model)
        save_model(outputs.model, model_folder)
        logging_started = time.perf_counter()
        model_id = job.tracker.log_model(run_id, model_folder, tags={"combination": combo})
        job.log.info(
            "MLflow model models:/%s logged in %.2f s",
            model_id,
            time.perf_counter() - logging_started,
        )
        job.write_json(
            job.output.metrics,
            outputs.metrics | {"mlflow_run_id": run_id, "mlflow_model_id": model_id},
        )
        job.track(
            metrics=outputs.run_metrics,
            artifacts={"model": [job.output.model, job.output.weights, job.output.metrics]},
            run_id=run_id,
        )
