#!/usr/bin/env bash
# Sets everything up (.venv with pinned packages), then runs the paper reproduction:
# snakemake on config/config.yaml with every core. Extra arguments go to snakemake, e.g.
#   ./reproduce.sh --configfile config/small.yaml      ./reproduce.sh -n
set -euo pipefail
cd "$(dirname "$0")"
tools/setup-env.sh
exec .venv/bin/snakemake --cores all --workflow-profile workflow/profiles/default "$@"
