"""Rule collection_plan: the paper's collection protocol as a table, one row per capture."""

from tdcr_mdn.capture.protocol import plan_captures
from tdcr_mdn.capture.raw import write_captures_csv
from tdcr_mdn.capture.simulate import settings_from_config
from tdcr_mdn.robot import CosseratRod, load_robot_spec
from tdcr_mdn.workflow import job_log

with job_log(snakemake) as log:
    rod = CosseratRod(load_robot_spec(snakemake.input.robot))
    settings = settings_from_config(snakemake.params.simulation, rod)
    plan = plan_captures(
        rod.spec,
        settings.grid,
        settings.starts_per_configuration,
        settings.shards,
        snakemake.params.seed,
    )
    log.info(
        "%d configurations x %d starts = %d captures in %d shards",
        len(settings.grid),
        settings.starts_per_configuration,
        len(plan),
        settings.shards,
    )
    write_captures_csv(snakemake.output.plan, plan)
