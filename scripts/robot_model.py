"""Rule robot_model: overview of the robot's Cosserat model (shapes, tensions, workspace)."""

from tdcr_mdn.figures.robot import plot_robot_model_summary, robot_model_summary
from tdcr_mdn.robot import CosseratRod, load_robot_spec
from tdcr_mdn.workflow import StageJob

with StageJob(snakemake) as job:
    rod = CosseratRod(load_robot_spec(job.input.robot))
    job.log.info("robot %s: %d tendons, %d steps", job.input.robot, rod.spec.n_tendons, rod.n_steps)
    summary = robot_model_summary(
        rod,
        pull_fractions=list(job.params.settings["pull_fractions"]),
        workspace_samples=job.params.settings["workspace_samples"],
        seed=job.params.seed,
        max_total_pull=job.params.max_total_pull,
    )
    job.log.info(
        "%.1f%% of random configurations of the support have a tendon within 2%% of max_tension",
        100 * summary["workspace_fraction_at_max_tension"],
    )
    for sweep in summary["tension_sweeps"]:
        job.log.info(
            "tendon %d alone: %.2f N at full pull, the tip moves %.1f mm over the top fifth",
            sweep["tendon"] + 1,
            sweep["tension"][-1],
            1e3 * sweep["tip_motion_top_fifth"],
        )
    plot_robot_model_summary(summary, job.output.figure)
    job.write_json(job.output.summary, summary)
