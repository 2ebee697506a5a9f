"""Rule hysteresis_figure: triangle-wave loops and arrival spread of the simulated robot."""

from tdcr_mdn.figures.hysteresis import hysteresis_summary, plot_hysteresis
from tdcr_mdn.io import write_json
from tdcr_mdn.robot import CosseratRod, load_robot_spec
from tdcr_mdn.robot.stochastic import RobotEffects
from tdcr_mdn.workflow import job_log

with job_log(snakemake) as log:
    rod = CosseratRod(load_robot_spec(snakemake.input.robot))
    section = snakemake.params.simulation
    effects = RobotEffects.from_config(section["robot_effects"], rod.spec.n_tendons)
    figure = section["hysteresis_figure"]
    summary = hysteresis_summary(
        rod, effects, figure["amplitude_fraction"], figure["arrival_starts"], snakemake.params.seed
    )
    log.info(
        "arrival spread: rms %.2f mm, max %.2f mm",
        summary["arrival_rms_mm"],
        summary["arrival_max_pairwise_mm"],
    )
    plot_hysteresis(summary, snakemake.output.figure)
    write_json(snakemake.output.summary, summary)
