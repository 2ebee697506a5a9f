"""Rule select_model: the paper's choice of K, the chosen model, Fig. 4, the parent's summary
(the parent run stays RUNNING: later stages log to it; the report ends it)."""

import json
import os
import shutil

from tdcr_mdn.figures.mdn import plot_fig4, plot_sweep
from tdcr_mdn.io import atomic_file, write_json
from tdcr_mdn.mdn.sweep import choose_model
from tdcr_mdn.tracking import Tracker
from tdcr_mdn.workflow import job_log

with job_log(snakemake) as log:
    results = [json.loads(open(p).read()) for p in snakemake.input.metrics]
    selection = choose_model(results)
    chosen = os.path.dirname(
        snakemake.input.metrics[
            results.index(
                next(
                    r
                    for r in results
                    if r["combination"] == selection["combination"]
                    and r["components"] == selection["components"]
                )
            )
        ]
    )
    for name, out in (
        ("model.pt", snakemake.output.weights),
        ("model.json", snakemake.output.model),
    ):
        with open(os.path.join(chosen, name), "rb") as source, atomic_file(out, "wb") as copy:
            shutil.copyfileobj(source, copy)
    selection["model_folder"] = chosen
    selection["per_model"] = [
        {
            k: r[k]
            for k in ("combination", "components", "test_nll", "best_val_nll", "train_seconds")
        }
        | {"collapsed": r["collapse"]["collapsed"]}
        for r in results
    ]
    plot_fig4(results, selection, snakemake.output.fig4)
    selection["swept_settings"] = plot_sweep(results, snakemake.output.sweep)
    write_json(snakemake.output.selection, selection)
    log.info(
        "chosen: %s K=%d (%s)",
        selection["combination"],
        selection["components"],
        selection["reason"],
    )
    parent = json.loads(open(snakemake.input.parent).read())
    tracker = Tracker(parent["tracking_uri"], parent["experiment"])
    run_id = parent["parent_run_id"]
    tracker.log_metrics(
        run_id,
        {"chosen_components": selection["components"], "chosen_test_nll": selection["test_nll"]},
    )
    for r in results:
        tracker.log_metrics(
            run_id, {f"test_nll_{r['combination']}": r["test_nll"]}, step=r["components"]
        )
    tracker.set_tag(run_id, "chosen", f"{selection['combination']} K={selection['components']}")
    tracker.log_artifact(run_id, snakemake.output.fig4, "figures")
    tracker.log_artifact(run_id, snakemake.output.sweep, "figures")
    tracker.log_artifact(run_id, snakemake.output.selection)
