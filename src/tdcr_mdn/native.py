"""Native libraries the RealSense and Open3D wheels expect from the system.

The open3d and pyrealsense2 wheels link against libusb-1.0 but do not ship it; on a machine
without the system package their import fails with ``libusb-1.0.so.0: cannot open shared
object file``. :func:`ensure_libusb` loads the copy shipped by the ``libusb-package``
wheel first (a system libusb is preferred when present); import the two through the helpers below.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import sys
from collections.abc import Iterator
from functools import cache
from types import ModuleType


@cache
def ensure_libusb() -> str:
    """Make libusb-1.0 loadable for later imports; returns the library that was loaded."""
    system = ctypes.util.find_library("usb-1.0")
    if system:
        ctypes.CDLL(system, mode=ctypes.RTLD_GLOBAL)
        return system
    import libusb_package

    path = libusb_package.get_library_path()
    if path is None:
        raise ImportError("libusb-1.0 not found: install libusb-1.0-0 or the libusb-package wheel")
    ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
    return str(path)


def import_open3d() -> ModuleType:
    """``import open3d`` with libusb loaded first."""
    ensure_libusb()
    import open3d

    return open3d


def import_pyrealsense2() -> ModuleType:
    """``import pyrealsense2`` with libusb loaded first."""
    ensure_libusb()
    import pyrealsense2

    return pyrealsense2


@contextlib.contextmanager
def silenced_native_stderr() -> Iterator[None]:
    """Send what native code writes to file descriptor 2 (e.g. open3d's PLY parser printing
    "RPly: Invalid file format") to /dev/null meanwhile; our own errors say it better."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
