# Cluster profile: every job an sbatch job, through snakemake-executor-plugin-slurm.
#
#   mlflow server --backend-store-uri sqlite:///$PWD/results/mlflow.db \
#       --serve-artifacts --artifacts-destination $PWD/results/mlflow-artifacts --host 0.0.0.0 &
#   export MLFLOW_TRACKING_URI=http://$(hostname):5000      # every job tracks through it
#   snakemake --workflow-profile workflow/profiles/slurm
#
# Jobs run where the cluster puts them and share the working directory; they report to the one
# tracking server instead of writing a SQLite file from many nodes. Threads, memory (MB) and
# runtime (minutes) per rule are below, sized from the paper-scale run's benchmark files with
# headroom; add your site's partition and account under default-resources (or pass
# --slurm-no-account). The plugin follows jobs with sacct; a cluster without accounting can use
# --slurm-status-command squeue (with MinJobAge of a few minutes at least).
executor: slurm
jobs: 50
latency-wait: 60
rerun-incomplete: true
show-failed-logs: true
retries: 1
default-resources:
  mem_mb: 2000
  runtime: 30
  # slurm_partition: "<partition>"
  # slurm_account: "<account>"
set-threads:
  simulate_shard: 1
  ingest_shard: 1
  train_model: 1
  timing: 2          # measures on a whole (small) node: the single calls use one core
  ik: 2
  planning: 1
  benchmark_cosserat: 1
set-resources:
  collection_plan: {mem_mb: 1000, runtime: 10}
  simulate_shard: {mem_mb: 1500, runtime: 30}
  ingest_shard: {mem_mb: 3000, runtime: 30}
  build_dataset: {mem_mb: 8000, runtime: 30}
  dataset_figures: {mem_mb: 8000, runtime: 15}
  train_model: {mem_mb: 4000, runtime: 60}
  select_model: {mem_mb: 2000, runtime: 10}
  fig5: {mem_mb: 6000, runtime: 15}
  timing: {mem_mb: 3000, runtime: 15}
  ik: {mem_mb: 6000, runtime: 30}
  planning: {mem_mb: 3000, runtime: 15}
  report: {mem_mb: 2000, runtime: 10}
