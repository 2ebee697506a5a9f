"""Rule validate_raw: the raw directory against its contract (docs/raw-data.md)."""

import os

from tdcr_mdn.capture.raw import validate_raw_directory
from tdcr_mdn.io import write_json
from tdcr_mdn.workflow import job_log

with job_log(snakemake) as log:
    summary = validate_raw_directory(os.path.dirname(snakemake.input.captures))
    log.info("%s", summary)
    write_json(snakemake.output.summary, summary)
