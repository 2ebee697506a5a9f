"""Rule fig5: samples of the chosen GMM beside the ground truth at two test configurations."""

import json
import os

from tdcr_mdn.figures.mdn import plot_fig5
from tdcr_mdn.mdn.data import load_split
from tdcr_mdn.mdn.trained import check_tendons, load_model
from tdcr_mdn.tracking import Tracker
from tdcr_mdn.workflow import job_log

with job_log(snakemake) as log:
    model = load_model(os.path.dirname(snakemake.input.model))
    test, metadata = load_split(os.path.dirname(snakemake.input.metadata), "test")
    check_tendons(model, metadata["n_tendons"], snakemake.input.metadata)
    shown = plot_fig5(
        model, test, snakemake.output.figure, snakemake.params.samples, snakemake.params.seed
    )
    log.info("Fig. 5 at test configurations %s", shown)
    parent = json.loads(open(snakemake.input.parent).read())
    tracker = Tracker(parent["tracking_uri"], parent["experiment"])
    tracker.log_artifact(parent["parent_run_id"], snakemake.output.figure, "figures")
