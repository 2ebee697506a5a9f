#!/usr/bin/env bash
# Sets everything up (as ./reproduce.sh does), then runs the test suite. Extra arguments go to
# pytest, e.g. ./test.sh -k cosserat
set -euo pipefail
cd "$(dirname "$0")"
tools/setup-env.sh
exec .venv/bin/python -m pytest "$@"
