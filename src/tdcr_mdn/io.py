"""Writing results so that a failure never leaves a partial file or folder behind.

Everything is written under a temporary name in the destination's folder and renamed into
place only once complete (a rename within one file system is atomic). A folder replaces only
an earlier version of itself, never a folder holding anything else. The file system's refusals
to create or rename an output (permissions, a read-only disk) becomes a one-line TdcrError.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import tempfile
from collections.abc import Collection, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from tdcr_mdn.errors import TdcrError

_DISK_FULL = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def cannot_write(path: str | Path, error: OSError) -> TdcrError:
    """The one-line error for an output that the file system refuses (permissions, a
    read-only or full disk, a missing parent)."""
    return TdcrError(f"{path}: cannot write ({error.strerror or error})")


@contextlib.contextmanager
def atomic_file(path: str | Path, mode: str = "w") -> Iterator[IO]:
    """An open temporary file that becomes ``path`` when the block succeeds. TdcrError when
    the file system refuses the temporary or the rename."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as error:
        raise cannot_write(path, error) from None
    try:
        with os.fdopen(fd, mode) as handle:
            yield handle
        try:
            os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; results are for everyone
            os.replace(tmp, path)
        except OSError as error:
            raise cannot_write(path, error) from None
    except OSError as error:
        Path(tmp).unlink(missing_ok=True)
        # a full disk while the block writes: the error names no file, but it is this one's
        if error.errno in _DISK_FULL and not error.filename:
            raise cannot_write(path, error) from None
        raise
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def check_writable(path: str | Path) -> None:
    """TdcrError unless an output could be created at ``path``: a temporary folder is made and
    removed in its nearest existing ancestor (what the atomic writers will do), so a long job
    learns before it starts, and nothing is left behind."""
    path = Path(path).absolute()
    ancestor = next(p for p in [path.parent, *path.parents] if p.exists())
    try:
        if not ancestor.is_dir():
            raise NotADirectoryError(20, "Not a directory")
        os.rmdir(tempfile.mkdtemp(dir=ancestor, prefix=".tdcr-mdn-probe."))
    except OSError as error:
        raise cannot_write(path, error) from None


def check_replaceable(path: str | Path, names: Collection[str], what: str = "folder") -> None:
    """TdcrError unless ``path`` may be replaced by a folder of ``names``: it does not exist, or
    it is a real folder (not a link) that holds nothing but entries of those names and does
    not hold the working directory. ``what`` names such a folder in the message."""
    path = Path(path)
    if path.is_symlink():
        raise TdcrError(f"{path}: is a symbolic link; give the {what} itself")
    if not path.exists():
        return
    if not path.is_dir():
        raise TdcrError(f"{path}: exists and is not a folder; not replaced")
    resolved, cwd = path.resolve(), Path.cwd().resolve()
    if cwd == resolved or resolved in cwd.parents:
        raise TdcrError(f"{path}: holds the working directory; not replaced")
    try:
        foreign = sorted(entry.name for entry in path.iterdir() if entry.name not in names)
    except OSError as error:
        raise TdcrError(f"{path}: cannot list ({error.strerror or error})") from None
    if foreign:
        shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
        raise TdcrError(
            f"{path}: not empty and not a {what} (it holds {shown}); not replaced: "
            "give a new or empty folder"
        )


@contextlib.contextmanager
def atomic_folder(path: str | Path, names: Collection[str] | None = None) -> Iterator[Path]:
    """A temporary folder that becomes ``path`` when the block succeeds.

    An existing ``path`` is replaced only when :func:`check_replaceable` allows it for
    ``names`` (default: the names the block wrote), so nothing but an earlier version of the
    same output is ever deleted; ``names`` given, that is checked before the block runs too.
    The old folder is moved aside before the new one takes its place, and removed after.
    TdcrError when the check fails or the file system refuses.
    """
    path = Path(path)
    if names is not None:
        check_replaceable(path, names)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}."))
    except OSError as error:
        raise cannot_write(path, error) from None
    old = staging.with_name(staging.name + ".old")
    try:
        yield staging
        check_replaceable(path, {p.name for p in staging.iterdir()} if names is None else names)
        try:
            os.chmod(staging, 0o777 & ~_umask())
            if path.exists():
                os.replace(path, old)
            try:
                os.replace(staging, path)
            except OSError:
                if old.exists():
                    os.replace(old, path)
                raise
        except OSError as error:
            raise cannot_write(path, error) from None
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


def write_text(path: str | Path, text: str) -> None:
    """Write text to path atomically."""
    with atomic_file(path) as handle:
        handle.write(text)


def write_json(path: str | Path, data: Any, allow_nan: bool = True) -> None:
    """Write data as indented JSON, atomically; ``allow_nan=False``: a NaN or infinity is a
    ValueError (JSON has no such number: write null)."""
    write_text(path, json.dumps(data, indent=1, allow_nan=allow_nan) + "\n")


def write_ply(path: str | Path, points: np.ndarray) -> None:
    """Write (N, 3) points (m) as a binary little-endian PLY of float32 x, y, z, atomically."""
    points = np.ascontiguousarray(points, dtype="<f4").reshape(-1, 3)
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment tdcr-mdn, metres\n"
        f"element vertex {len(points)}\nproperty float x\nproperty float y\nproperty float z\n"
        "end_header\n"
    ).encode("ascii")
    with atomic_file(path, "wb") as handle:
        handle.write(header)
        handle.write(points.tobytes())
