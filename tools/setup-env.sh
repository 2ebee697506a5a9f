#!/usr/bin/env bash
# Creates .venv (Python 3.11) with the pinned packages and the project installed editable.
# Idempotent: does nothing when pyproject.toml and requirements.lock are unchanged since the
# last successful setup. Called by ./reproduce.sh and ./test.sh.
set -euo pipefail
cd "$(dirname "$0")/.."

python=""
for candidate in "${PYTHON:-}" python3.11 python3; do
  if [ -n "$candidate" ] && command -v "$candidate" >/dev/null 2>&1 &&
     "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
    python=$candidate
    break
  fi
done
if [ -z "$python" ]; then
  echo "setup: Python 3.11 not found (set PYTHON=/path/to/python3.11)" >&2
  exit 1
fi

stamp=.venv/.setup-stamp
wanted=$(cat pyproject.toml requirements.lock | sha256sum | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$wanted" ] && [ -x .venv/bin/python ]; then
  exit 0
fi

echo "setup: installing the pinned environment into .venv (first time: several minutes)" >&2
[ -x .venv/bin/python ] || "$python" -m venv .venv
# torch==2.13.0 resolves to the CPU wheel kept on this machine's disk (see README)
# (the filter drops pip's notes about this machine's empty local index folders)
.venv/bin/python -m pip install --quiet --disable-pip-version-check \
  -c requirements.lock -e ".[dev]" \
  2> >(grep -v "is ignored: it is neither a file nor a directory" >&2)
# open3d and pyrealsense2 need libusb-1.0 at import: tdcr_mdn.native loads the copy that the
# libusb-package wheel ships. Checking both imports here catches a broken install early.
.venv/bin/python -c "
from tdcr_mdn.native import import_open3d, import_pyrealsense2
import_open3d(); import_pyrealsense2()
import tdcr_mdn.robot  # compiles and caches the numba kernels once
"
echo "$wanted" > "$stamp"
echo "setup: done" >&2
