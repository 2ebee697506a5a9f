"""Rule collection_plan: the paper's collection protocol as a table, one row per capture (the
grid's targets, then the off-grid set's, column set)."""

from tdcr_mdn.capture.protocol import offgrid_from_config, plan_captures
from tdcr_mdn.capture.raw import write_captures_csv
from tdcr_mdn.capture.simulate import SimulationSettings
from tdcr_mdn.robot import CosseratRod, load_robot_spec
from tdcr_mdn.workflow import StageJob

with StageJob(snakemake) as job:
    rod = CosseratRod(load_robot_spec(job.input.robot))
    settings = SimulationSettings.from_config(job.params.settings, rod)
    offgrid = offgrid_from_config(rod.spec, settings.grid, job.params.settings, job.params.seed)
    plan = plan_captures(
        rod.spec,
        settings.grid,
        settings.starts_per_configuration,
        settings.shards,
        job.params.seed,
        offgrid=offgrid,
    )
    job.log.info(
        "%d grid + %d off-grid configurations x %d starts = %d captures in %d shards",
        len(settings.grid),
        len(offgrid),
        settings.starts_per_configuration,
        len(plan),
        settings.shards,
    )
    write_captures_csv(job.output.plan, plan)
