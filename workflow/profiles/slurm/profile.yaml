# Cluster profile: every job an sbatch job, through snakemake-executor-plugin-slurm.
#
#   mlflow server --backend-store-uri sqlite:///$PWD/results/mlflow.db \
#       --serve-artifacts --artifacts-destination $PWD/results/mlflow-artifacts --host 0.0.0.0 &
#   export MLFLOW_TRACKING_URI=http://$(hostname):5000      # every job tracks through it
#   snakemake --workflow-profile workflow/profiles/slurm
#
# Jobs run where the cluster puts them and share the working directory; they report to the one
# tracking server instead of writing a SQLite file from many nodes. Each rule's threads, memory
# (MB) and runtime (minutes) are in its rule file (workflow/rules/); this profile only sets what
# a cluster needs besides: the resources of a rule that names none (default-resources; add your
# site's partition and account there, or pass --slurm-no-account), and the threads of the two
# jobs that take a whole machine (threads: whole_machine in their rules, workflow.cores), which here take a
# whole (small) node. `cores` is the machine size those rules read and the most threads a job
# may take (the cluster, not Snakemake, schedules the jobs). The plugin follows jobs with sacct; a cluster without
# accounting can use --slurm-status-command squeue (with MinJobAge of a few minutes at least).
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
cores: 256
set-threads:
  timing: 2          # a whole (small) node: the single calls use one core, the batches both
  benchmark_cosserat: 1
