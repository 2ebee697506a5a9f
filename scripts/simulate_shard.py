"""Rule simulate_shard: one simulated collection session, its bags and its captures."""

import numpy as np
import pandas as pd

from tdcr_mdn.capture.raw import write_captures_csv
from tdcr_mdn.capture.simulate import settings_from_config, simulate_shard
from tdcr_mdn.robot import CosseratRod, load_robot_spec
from tdcr_mdn.workflow import job_log

with job_log(snakemake) as log:
    rod = CosseratRod(load_robot_spec(snakemake.input.robot))
    settings = settings_from_config(snakemake.params.simulation, rod)
    shard = int(snakemake.wildcards.shard)
    plan = pd.read_csv(snakemake.input.plan)
    bag_paths = dict(zip(snakemake.params.cameras, snakemake.output.bags, strict=True))
    captures, truth = simulate_shard(
        rod,
        settings,
        plan,
        shard,
        bag_paths,
        seed=snakemake.params.seed,
        threads=snakemake.threads,
        log=log,
    )
    np.savez_compressed(snakemake.output.truth, **truth)
    write_captures_csv(snakemake.output.captures, captures)
