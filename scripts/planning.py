"""Rule planning: PRM, collision bound, Bayesian optimisation, Monte Carlo; Figs. 6-7; MLflow."""

import json
import os

import numpy as np
import pandas as pd

from tdcr_mdn.figures.planning import plot_fig6, plot_fig7
from tdcr_mdn.io import atomic_file, write_json
from tdcr_mdn.mdn.train import load_model
from tdcr_mdn.planning.config import environment_from_config, planning_settings
from tdcr_mdn.planning.stage import plan
from tdcr_mdn.tracking import Tracker
from tdcr_mdn.workflow import job_log

with job_log(snakemake) as log:
    section = snakemake.params.settings
    mesh = snakemake.input.mesh if snakemake.input.mesh else None
    environment = environment_from_config(section, mesh)
    log.info("environment: %s, %d triangles", environment.source, len(environment.triangles))
    model = load_model(os.path.dirname(snakemake.input.model))
    settings = planning_settings(section, snakemake.params.seed)
    report = plan(model, environment, settings, progress=log.info)

    rows = []
    for name, trajectory in report["trajectories"].items():
        for i, (q, bound, mc) in enumerate(
            zip(trajectory["states"], trajectory["bounds"], trajectory["monte_carlo"], strict=True)
        ):
            rows.append(
                {"trajectory": name, "state": i}
                | {f"d{j + 1}": v for j, v in enumerate(q)}
                | {"bound": bound, "monte_carlo": mc}
            )
    home = np.zeros(model.n_tendons)
    robot = model.sample(
        home, section["fig6_samples"], np.random.default_rng(snakemake.params.seed)
    )
    tips = {k: np.array(v["tips"]) for k, v in report["trajectories"].items()}
    plot_fig6(environment, robot, snakemake.output.fig6, tips)
    plot_fig7(report, snakemake.output.fig7)
    environment.save(snakemake.output.environment)
    with atomic_file(snakemake.output.trajectories, "w") as handle:
        pd.DataFrame(rows).to_csv(handle, index=False)
    with atomic_file(snakemake.output.optimisation, "w") as handle:
        pd.DataFrame(report["history"]).to_csv(handle, index=False)
    write_json(snakemake.output.report, report)

    parent = json.loads(open(snakemake.input.parent).read())
    tracker = Tracker(parent["tracking_uri"], parent["experiment"])
    run_id = parent["parent_run_id"]
    metrics = {
        "planning.nominal_bound": report["nominal"]["bound"],
        "planning.optimised_bound": report["optimised"]["bound"],
        "planning.nominal_monte_carlo": report["nominal"]["monte_carlo"]["estimate"],
        "planning.optimised_monte_carlo": report["optimised"]["monte_carlo"]["estimate"],
        "planning.reduction": report["reduction"],
        "planning.state_bound_ms": report["state_bound_ms"],
        "planning.seconds": report["seconds"]["total"],
    }
    tracker.log_metrics(run_id, metrics)
    for h in report["history"]:
        tracker.log_metrics(
            run_id, {"planning.trajectory_bound": h["trajectory_bound"]}, step=h["iteration"]
        )
    for path in (snakemake.output.fig6, snakemake.output.fig7):
        tracker.log_artifact(run_id, path, "figures")
    for path in (
        snakemake.output.report,
        snakemake.output.trajectories,
        snakemake.output.optimisation,
    ):
        tracker.log_artifact(run_id, path, "planning")
