"""The project's own hygiene: lint clean, and the native libraries the RealSense stack needs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from conftest import REPO


def test_ruff_is_clean():
    ruff = str(Path(sys.executable).with_name("ruff"))
    result = subprocess.run([ruff, "check", "."], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout
    result = subprocess.run(
        [ruff, "format", "--check", "."], cwd=REPO, capture_output=True, text=True
    )
    assert result.returncode == 0, result.stdout


def test_open3d_and_pyrealsense2_import_without_a_system_libusb():
    code = (
        "from tdcr_mdn.native import import_open3d, import_pyrealsense2\n"
        "o3d = import_open3d(); rs = import_pyrealsense2()\n"
        "assert hasattr(o3d.t.io, 'RSBagReader'); assert hasattr(rs, 'pipeline')\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
