"""Rule report: the self-contained HTML report, logged to the reproduction's MLflow run, which
is FINISHED then (every stage that logs to it is done)."""

import json
from pathlib import Path

from tdcr_mdn.io import write_text
from tdcr_mdn.report.inputs import ReportInputs, gather
from tdcr_mdn.report.page import render
from tdcr_mdn.tracking import Tracker
from tdcr_mdn.workflow import job_log

with job_log(snakemake) as log:
    i = snakemake.input
    figures = {
        "robot_model": i.robot_model,
        **({"hysteresis": i.hysteresis[0]} if i.hysteresis else {}),
        **({"offgrid_shapes": i.offgrid_shapes[0]} if i.offgrid_shapes else {}),
        "fig3": i.fig3,
        "dataset_spread": i.dataset_spread,
        "fig4": i.fig4,
        "sweep": i.sweep,
        "fig5": i.fig5,
        "timing": i.timing_figure,
        "fig6": i.fig6,
        "fig7": i.fig7,
        "fig8": i.fig8,
        "fig9": i.fig9,
        "calibration": i.calibration_figure,
    }
    inputs = ReportInputs(
        dataset=Path(i.dataset),
        raw_summary=Path(i.raw_summary),
        selection=Path(i.selection),
        model_metrics=[Path(p) for p in i.metrics],
        timing=Path(i.timing),
        ik=Path(i.ik),
        planning=Path(i.planning),
        calibration=Path(i.calibration),
        figures={k: Path(v) for k, v in figures.items()},
        benchmarks=Path(snakemake.params.benchmarks),
        snakefile=Path(snakemake.params.repo) / "Snakefile",
    )
    values = gather(inputs)
    page = render(
        values,
        inputs.figures,
        ", ".join(snakemake.params.configfiles) or "config",
        Path(snakemake.params.repo),
    )
    write_text(snakemake.output.report, page)
    log.info("report: %d bytes, %d figures", len(page), len(figures))

    parent = json.loads(open(i.parent).read())
    tracker = Tracker(parent["tracking_uri"], parent["experiment"])
    run_id = parent["parent_run_id"]
    for path in figures.values():
        tracker.log_artifact(run_id, path, "figures")
    tracker.log_artifact(run_id, snakemake.output.report)
    tracker.set_tag(run_id, "report", "report.html")
    tracker.finish(run_id)
