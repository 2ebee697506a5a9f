"""Rule calibration: the chosen model's highest-density-region coverage on the held-out splits."""

import json
import os

import numpy as np
import torch

from tdcr_mdn.figures.calibration import plot_reliability
from tdcr_mdn.io import write_json
from tdcr_mdn.mdn.calibration import calibration
from tdcr_mdn.mdn.data import load_split
from tdcr_mdn.mdn.trained import check_tendons, load_model
from tdcr_mdn.tracking import Tracker
from tdcr_mdn.workflow import job_log

with job_log(snakemake) as log:
    torch.set_num_threads(snakemake.threads)
    settings = snakemake.params.settings
    model = load_model(os.path.dirname(snakemake.input.model))
    folder = os.path.dirname(snakemake.input.metadata)
    metadata = json.loads(open(snakemake.input.metadata).read())
    check_tendons(model, metadata["n_tendons"], snakemake.input.metadata)
    splits = {}
    for index, name in enumerate(("test", "offgrid")):
        if not metadata["split"].get(name):
            log.info("split %s: no configurations in this dataset, left out", name)
            continue
        data, _ = load_split(folder, name)
        rng = np.random.default_rng([snakemake.params.seed, 0xCA1, index])
        splits[name] = calibration(
            model, data, rng, settings["samples"], settings["points_per_configuration"]
        )
        log.info(
            "split %s: calibration error %.4f over %d configurations; observed %s at levels %s",
            name,
            splits[name]["calibration_error"],
            splits[name]["configurations"],
            np.round(splits[name]["observed"], 3).tolist(),
            splits[name]["levels"],
        )
    plot_reliability(splits, snakemake.output.figure)
    write_json(snakemake.output.summary, splits)

    parent = json.loads(open(snakemake.input.parent).read())
    tracker = Tracker(parent["tracking_uri"], parent["experiment"])
    run_id = parent["parent_run_id"]
    tracker.log_metrics(
        run_id,
        {f"calibration.{name}.error": entry["calibration_error"] for name, entry in splits.items()},
    )
    tracker.log_artifact(run_id, snakemake.output.figure, "figures")
    tracker.log_artifact(run_id, snakemake.output.summary, "evaluation")
