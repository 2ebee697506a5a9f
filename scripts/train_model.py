"""Rule train_model: one model of the sweep (a combination, K and seed), evaluated on the
validation split (which chooses K) and the test split, tracked as a child run of the sweep's
parent (FINISHED when the model is saved, FAILED if the job fails, KILLED if interrupted) that
holds the model as an MLflow pyfunc model (besides its plain files)."""

import json
import os
import time

from tdcr_mdn.io import write_json
from tdcr_mdn.mdn.data import load_split, robot_limits
from tdcr_mdn.mdn.model import eq7_loss
from tdcr_mdn.mdn.settings import TrainSettings
from tdcr_mdn.mdn.train import dataset_nll, split_training, train, weight_statistics
from tdcr_mdn.mdn.trained import save_model
from tdcr_mdn.tracking import Tracker, source_tags
from tdcr_mdn.workflow import job_log

with job_log(snakemake) as log:
    parent = json.loads(open(snakemake.input.parent).read())
    k = int(snakemake.wildcards.k)
    combo = snakemake.wildcards.combo
    seed = int(snakemake.wildcards.seed)
    settings = TrainSettings(
        components=k,
        seed=seed,
        validation_seed=snakemake.params.validation_seed,
        **snakemake.params.settings,
    )
    folder = os.path.dirname(snakemake.input.metadata)
    data, metadata = load_split(folder, "train")
    test, _ = load_split(folder, "test")
    tracker = Tracker(parent["tracking_uri"], parent["experiment"])
    name = f"K{k}-seed{seed}" if combo == "default" else f"{combo} K{k}-seed{seed}"
    run_id = tracker.start_child(
        name,
        parent_run_id=parent["parent_run_id"],
        tags={
            "tdcr_mdn.kind": "train",
            "combination": combo,
            "seed": str(seed),
            **source_tags(parent.get("git_commit")),
        },
    )
    with tracker.running(run_id):
        tracker.log_params(
            run_id, {**settings.__dict__, "combination": combo, "train_configurations": len(data)}
        )

        def on_epoch(epoch, train_nll, val_nll):
            tracker.log_metrics(run_id, {"train_nll": train_nll, "val_nll": val_nll}, step=epoch)

        model = train(
            data, robot_limits(metadata), settings, on_epoch, log, threads=snakemake.threads
        )
        started = time.perf_counter()
        # every point of the validation configurations: the number K is chosen on
        _, validation = split_training(data, settings)
        val_nll, val_points = dataset_nll(model, validation)
        test_nll, test_points = dataset_nll(model, test)
        collapse = weight_statistics(
            model,
            validation.displacements,
            snakemake.params.collapse_threshold,
            snakemake.params.duplicate_overlap,
        )
        model_folder = os.path.dirname(snakemake.output.model)
        save_model(model, model_folder)
        logging_started = time.perf_counter()
        model_id = tracker.log_model(run_id, model_folder, tags={"combination": combo})
        log.info(
            "MLflow model models:/%s logged in %.2f s",
            model_id,
            time.perf_counter() - logging_started,
        )
        metrics = {
            "combination": combo,
            "components": k,
            "seed": seed,
            "settings": settings.__dict__,
            "val_nll": val_nll,
            "val_points": val_points,
            "val_configurations": len(validation),
            "test_nll": test_nll,
            "test_loss_eq7": float(eq7_loss(test_nll)),
            "test_points": test_points,
            "test_configurations": len(test),
            "best_val_nll": model.history["best_val_nll"],
            "best_epoch": model.history["best_epoch"],
            "train_seconds": model.history["train_seconds"],
            "evaluate_seconds": time.perf_counter() - started,
            "collapse": collapse,
            "mlflow_run_id": run_id,
            "mlflow_model_id": model_id,
        }
        write_json(snakemake.output.metrics, metrics)
        tracker.log_metrics(
            run_id,
            {
                "val_nll_all_points": val_nll,
                "test_nll": test_nll,
                "test_loss_eq7": metrics["test_loss_eq7"],
                "best_val_nll": metrics["best_val_nll"],
                "collapsed_components": collapse["collapsed"],
                "min_peak_weight": min(collapse["weight_max"]),
                "train_seconds": metrics["train_seconds"],
            },
        )
        for name in ("model.json", "model.pt", "metrics.json"):
            tracker.log_artifact(run_id, os.path.join(model_folder, name), "model")
        log.info(
            "K=%d seed %d: validation NLL %.4f, test NLL %.4f nats/point (Eq. 7: %.4f), "
            "%d collapsed",
            k,
            seed,
            val_nll,
            test_nll,
            metrics["test_loss_eq7"],
            collapse["collapsed"],
        )
