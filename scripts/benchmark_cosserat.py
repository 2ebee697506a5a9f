"""Rule benchmark_cosserat: per-call times of the Cosserat rod model on one core."""

from tdcr_mdn.io import write_json, write_text
from tdcr_mdn.timing import benchmark_cosserat, format_cosserat_benchmark
from tdcr_mdn.workflow import job_log

with job_log(snakemake) as log:
    p = snakemake.params
    report = benchmark_cosserat(
        snakemake.input.robot,
        samples=p.samples,
        warmup=p.warmup,
        path_step=p.path_step,
        seed=p.seed,
    )
    table = format_cosserat_benchmark(report)
    log.info("\n%s", table)
    write_text(snakemake.output.table, table + "\n")
    write_json(snakemake.output.report, report)
