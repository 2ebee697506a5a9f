"""Point clouds from files (PLY, PCD, XYZ, PTS, .npy) and their check: finite (N, 3) points in
metres; what IK reads as a desired cloud."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tdcr_mdn.errors import TdcrError


def check_cloud(points: np.ndarray, source: str) -> np.ndarray:
    """(N, 3) float64 points, or TdcrError naming the source: empty, mis-shaped, non-finite."""
    cloud = np.asarray(points, dtype=np.float64)
    if cloud.ndim != 2 or cloud.shape[1] != 3:
        raise TdcrError(f"{source}: expected (N, 3) points, got shape {cloud.shape}")
    if len(cloud) == 0:
        raise TdcrError(f"{source}: the point cloud is empty")
    bad = ~np.isfinite(cloud).all(axis=1)
    if bad.any():
        raise TdcrError(
            f"{source}: {int(bad.sum())} of {len(cloud)} points are not finite "
            f"(first: row {int(np.argmax(bad))})"
        )
    return cloud


def read_cloud(path: str | Path) -> np.ndarray:
    """Points (N, 3) in metres from a point-cloud file (PLY, PCD, XYZ, PTS: open3d's readers;
    .npy: an (N, 3) array). TdcrError for a missing file, one that is not a point cloud, or an
    empty or non-finite cloud."""
    path = Path(path)
    if not path.is_file():
        raise TdcrError(f"{path}: {'not a file' if path.exists() else 'no such file'}")
    if path.suffix.lower() == ".npy":
        try:
            points = np.load(path, allow_pickle=False)
        except ValueError as error:
            raise TdcrError(f"{path}: not a numpy array file ({error})") from None
        return check_cloud(points, str(path))
    if path.suffix.lower() not in {".ply", ".pcd", ".xyz", ".xyzn", ".xyzrgb", ".pts"}:
        raise TdcrError(f"{path}: not a point-cloud file (.ply, .pcd, .xyz, .pts or .npy)")
    from tdcr_mdn.native import import_open3d, silenced_native_stderr

    o3d = import_open3d()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    with silenced_native_stderr():
        cloud = o3d.io.read_point_cloud(str(path))
    points = np.asarray(cloud.points)
    if len(points) == 0:
        raise TdcrError(f"{path}: no points read (not a point cloud, or an empty one)")
    return check_cloud(points, str(path))
