#!/usr/bin/env bash
# Sets everything up (.venv with pinned packages), then runs the paper reproduction:
# snakemake on config/config.yaml with every core. Extra arguments go to snakemake, e.g.
#   ./reproduce.sh --configfile config/small.yaml      ./reproduce.sh -n
# One at a time per working directory; after a hard kill, the stale Snakemake lock is removed
# and the killed run's MLflow runs are marked KILLED first (tdcr_mdn.workflow.launch).
set -euo pipefail
cd "$(dirname "$0")"
tools/setup-env.sh
exec .venv/bin/python -m tdcr_mdn.workflow \
  .venv/bin/snakemake --cores all --workflow-profile workflow/profiles/default "$@"
