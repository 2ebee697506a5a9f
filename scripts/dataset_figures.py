"""Rule dataset_figures: Fig. 3 of the paper and the spread of the geometry over the dataset."""

import numpy as np

from tdcr_mdn.figures.dataset import capture_tips, plot_fig3, plot_spread, spread_summary
from tdcr_mdn.ingest.dataset import read_dataset
from tdcr_mdn.workflow import StageJob

with StageJob(snakemake) as job:
    configurations, points, _ = read_dataset(job.input.metadata.rsplit("/", 1)[0])
    tips = capture_tips(points)
    summary = spread_summary(tips)
    # Fig. 3 at the training configuration whose captures spread the most (as the paper's
    # right panel shows the variability)
    train = set(configurations.loc[configurations["split"] == "train", "config_id"])
    by_config = tips.groupby("config_id")[["x", "y", "z"]].agg(np.ptp).max(axis=1)
    config_id = int(by_config[by_config.index.isin(train)].idxmax())
    plot_fig3(configurations, points, config_id, job.output.fig3, seed=job.params.seed)
    plot_spread(tips, summary, job.output.spread, seed=job.params.seed)
    job.log.info(
        "Fig. 3 at configuration %d; tip spread median %.2f mm",
        config_id,
        summary["tip_spread_mm"]["median"],
    )
    job.write_json(job.output.summary, {"fig3_config_id": config_id, **summary})
