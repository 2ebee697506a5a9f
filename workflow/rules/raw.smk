# The raw directory, simulated or recorded on a real rig: checked against the contract of
# docs/raw-data.md before anything reads it. `snakemake --cores all raw` stops here.


rule validate_raw:
    """Checks captures.csv, cameras.yaml and the bags; summarises the raw directory."""
    input:
        captures=f"{RAW_DIR}/captures.csv",
        cameras=f"{RAW_DIR}/cameras.yaml",
    output:
        summary="results/raw_summary.json",
    log:
        "results/logs/validate_raw.log",
    benchmark:
        "results/benchmarks/rules/validate_raw.tsv"
    conda:
        ENV
    script:
        "../../scripts/validate_raw.py"


rule raw:
    input:
        "results/raw_summary.json",
        *(["results/sim/hysteresis.png"] if SIMULATE else []),
