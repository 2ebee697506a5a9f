"""Registration of the cameras: each camera's pose refined relative to the first camera's.

A rig's calibration leaves the cameras misregistered by millimetres and tenths of a degree, and
the merged clouds then show the robot's surface twice, offset: every learned Gaussian widens.
The first camera of cameras.yaml defines the world (the robot base) frame: a rig locates the
robot's base (its mount) in that camera, so its pose is kept as it is, and every other camera
is refined to agree with it, once per dataset, on a few captures' clouds:

* the clouds: each camera's frames of ``captures`` captures (the first ones of each shard in
  time), deprojected and moved to the robot frame by the pose of cameras.yaml; the points
  outside the ingestion's crop box (table, mount: they never move) pooled over the captures,
  those inside (the robot) kept per capture, so that a correspondence always pairs the same
  capture's points; each downsampled to ``voxel_size``, normals by open3d (oriented to the
  camera);
* the overlap: the cameras look at the robot from opposite sides, so most of what one sees the
  other does not (the far side of the tube, of the mount, of the disks' rims). A point is kept
  only where its surface faces the other camera too (within the cameras' grazing limit), and a
  correspondence only where the two normals agree, so that the far side's points never pull
  the near side's (they would bias the fit by the tube's diameter);
* the fit: point-to-plane ICP (open3d's estimation, a Tukey robust kernel) with nearest
  neighbours within a gate of 4, 2 and then 1 times ``max_correspondence_distance``.

Bad input (too few points both cameras see, an ICP that does not converge) is one line naming
the cameras and the captures.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tdcr_mdn.capture.camera import check_rigid, pose_error
from tdcr_mdn.capture.raw import CameraRecord
from tdcr_mdn.errors import TdcrError
from tdcr_mdn.ingest.pointcloud import BoundingBox, deproject, transform_points
from tdcr_mdn.native import import_open3d

GATES = (4.0, 2.0, 1.0)  # the ICP's correspondence gates, times max_correspondence_distance
MAX_ITERATIONS = 60  # per gate
CONVERGED_M = 1e-6  # an ICP step below 1 um and ...
CONVERGED_RAD = 1e-5  # ... 0.0006 deg ends a gate
COVISIBLE_COS = math.cos(math.radians(80.0))  # a surface the other camera sees within 80 deg
NORMALS_AGREE_COS = math.cos(math.radians(45.0))
MIN_POINTS = 500  # per camera, of the surfaces both cameras see
MIN_CORRESPONDENCES = 300
TIME_TOLERANCE_S = 1e-6
FRAME = "robot base, as the first camera's pose in cameras.yaml places it"


@dataclass(frozen=True)
class RegistrationOptions:
    """``ingest.register`` of the config (see the schema)."""

    enabled: bool = False
    captures: int = 48
    voxel_size: float = 0.001
    max_correspondence_distance: float = 0.002

    @classmethod
    def from_config(cls, section: Mapping[str, Any]) -> RegistrationOptions:
        return cls(**section)


@dataclass
class CameraClouds:
    """One camera's clouds (robot frame by its cameras.yaml pose, m): ``groups[0]`` the static
    scene pooled over the captures, ``groups[k]`` the robot in the k-th capture; ``centre`` the
    camera's position."""

    centre: np.ndarray
    groups: list[np.ndarray]


def select_captures(captures: pd.DataFrame, count: int) -> pd.DataFrame:
    """The captures to register on: the first ones in time of each shard, as evenly over the
    shards as count allows (a bag is then read only up to them), ordered by shard and time."""
    shards = sorted(captures["shard"].unique())
    per_shard = math.ceil(count / len(shards))
    chosen = [
        captures[captures["shard"] == shard].sort_values("t_start").head(per_shard)
        for shard in shards
    ]
    # round robin over the shards' heads, so that count < shards still spreads them
    table = pd.concat(chosen).assign(_rank=lambda t: t.groupby("shard").cumcount())
    table = table.sort_values(["_rank", "shard"], kind="stable").head(count)
    return table.drop(columns="_rank").sort_values(["shard", "t_start"]).reset_index(drop=True)


def _ids_text(ids: list[int]) -> str:
    shown = ", ".join(str(i) for i in ids[:8])
    return shown + (f", ... ({len(ids)} captures)" if len(ids) > 8 else "")


def camera_clouds(
    centre: np.ndarray, captures: list[np.ndarray], crop: BoundingBox, voxel_size: float
) -> CameraClouds:
    """One camera's :class:`CameraClouds` from its points of each capture (robot frame, m):
    those outside the crop box pooled, those inside kept per capture, all downsampled."""
    from tdcr_mdn.ingest.pointcloud import voxel_downsample

    inside = [crop.contains(points) for points in captures]
    static = [points[~keep] for points, keep in zip(captures, inside, strict=True)]
    robot = [points[keep] for points, keep in zip(captures, inside, strict=True)]
    groups = [np.concatenate(static) if static else np.zeros((0, 3)), *robot]
    return CameraClouds(
        np.asarray(centre, dtype=float), [voxel_downsample(g, voxel_size) for g in groups]
    )


def read_registration_clouds(
    raw_dir: str | Path,
    selected: pd.DataFrame,
    cameras: list[CameraRecord],
    crop: BoundingBox,
    voxel_size: float,
) -> dict[str, CameraClouds]:
    """Each camera's clouds of the selected captures (see :class:`CameraClouds`)."""
    from tdcr_mdn.capture.playback import read_depth_frames
    from tdcr_mdn.ingest.shard import camera_intrinsics

    raw_dir = Path(raw_dir)
    out = {}
    for camera in cameras:
        per_capture: list[list[np.ndarray]] = [[] for _ in range(len(selected))]
        for shard, rows in selected.groupby("shard", sort=True):
            t_start, t_end = rows["t_start"].to_numpy(), rows["t_end"].to_numpy()
            positions = rows.index.to_numpy()
            for frame in read_depth_frames(raw_dir / camera.bags[int(shard)]):
                if frame.time_s > t_end[-1] + TIME_TOLERANCE_S:
                    break  # past the last chosen capture: the rest of the bag is not needed
                k = int(np.searchsorted(t_start, frame.time_s + TIME_TOLERANCE_S, "right")) - 1
                if k < 0 or frame.time_s > t_end[k] + TIME_TOLERANCE_S:
                    continue
                points = deproject(
                    frame.depth, camera_intrinsics(camera, frame.intrinsics), frame.depth_units
                )
                per_capture[positions[k]].append(transform_points(points, camera.camera_to_robot))
        out[camera.name] = camera_clouds(
            camera.camera_to_robot[:3, 3],
            [np.concatenate(p) if p else np.zeros((0, 3)) for p in per_capture],
            crop,
            voxel_size,
        )
    return out


def _normals(points: np.ndarray, centre: np.ndarray, voxel_size: float) -> np.ndarray:
    """Unit normals (open3d, from the neighbours within 3 voxels), turned towards the camera."""
    if len(points) < 3:
        return np.zeros_like(points)
    o3d = import_open3d()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel_size, max_nn=20))
    cloud.orient_normals_towards_camera_location(centre)
    return np.asarray(cloud.normals)


def _covisible(points: np.ndarray, normals: np.ndarray, other_centre: np.ndarray) -> np.ndarray:
    """Which points lie on a surface that faces the other camera too."""
    towards = other_centre - points
    towards /= np.linalg.norm(towards, axis=1, keepdims=True)
    return (normals * towards).sum(axis=1) > COVISIBLE_COS


@dataclass
class IcpResult:
    """The correction (4x4, robot frame: refined pose = correction @ cameras.yaml's pose) and
    its residual at the last gate."""

    correction: np.ndarray
    fitness: float  # share of the source camera's kept points with a correspondence
    inlier_rmse_mm: float  # point-to-plane residual of the correspondences
    correspondences: int
    iterations: int
    source_points: int
    target_points: int


def icp(
    target: CameraClouds,
    source: CameraClouds,
    options: RegistrationOptions,
    where: str,
) -> IcpResult:
    """Point-to-plane ICP of the source camera's clouds onto the target camera's, group by
    group (module docstring); TdcrError starting with ``where`` when it cannot be done."""
    from scipy.spatial import cKDTree

    o3d = import_open3d()
    voxel = options.voxel_size
    tgt, tgt_n, src, src_n, trees = [], [], [], [], []
    for t_points, s_points in zip(target.groups, source.groups, strict=True):
        tn = _normals(t_points, target.centre, voxel)
        sn = _normals(s_points, source.centre, voxel)
        keep_t = _covisible(t_points, tn, source.centre) if len(t_points) else []
        keep_s = _covisible(s_points, sn, target.centre) if len(s_points) else []
        if len(t_points) < 3 or len(s_points) < 3 or not np.any(keep_t) or not np.any(keep_s):
            continue
        tgt.append(t_points[keep_t])
        tgt_n.append(tn[keep_t])
        src.append(s_points[keep_s])
        src_n.append(sn[keep_s])
        trees.append(cKDTree(tgt[-1]))
    n_src, n_tgt = sum(len(p) for p in src), sum(len(p) for p in tgt)
    if min(n_src, n_tgt) < MIN_POINTS:
        raise TdcrError(
            f"{where}: only {min(n_src, n_tgt)} points lie on surfaces both cameras see "
            f"(needs {MIN_POINTS}): do their views overlap? (or set ingest.register.enabled: "
            "false)"
        )
    tgt_offsets = np.cumsum([0] + [len(p) for p in tgt[:-1]])
    target_cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.concatenate(tgt)))
    target_cloud.normals = o3d.utility.Vector3dVector(np.concatenate(tgt_n))
    src_all, src_n_all = np.concatenate(src), np.concatenate(src_n)
    src_offsets = np.cumsum([0] + [len(p) for p in src[:-1]])
    correction = np.eye(4)
    iterations = 0

    def correspondences(gate: float) -> tuple[np.ndarray, np.ndarray]:
        """(source index, target index) pairs within the gate whose normals agree, and the
        moved source points."""
        rotation, shift = correction[:3, :3], correction[:3, 3]
        moved = src_all @ rotation.T + shift
        turned = src_n_all @ rotation.T
        pairs = []
        for g, tree in enumerate(trees):
            rows = slice(src_offsets[g], src_offsets[g] + len(src[g]))
            distance, index = tree.query(moved[rows], distance_upper_bound=gate)
            found = np.isfinite(distance)
            i = np.nonzero(found)[0]
            j = index[found]
            agree = (turned[rows][i] * tgt_n[g][j]).sum(axis=1) > NORMALS_AGREE_COS
            pairs.append(np.column_stack([i[agree] + src_offsets[g], j[agree] + tgt_offsets[g]]))
        return np.concatenate(pairs), moved

    for step_number, factor in enumerate(GATES):
        gate = factor * options.max_correspondence_distance
        estimation = o3d.pipelines.registration.TransformationEstimationPointToPlane(
            o3d.pipelines.registration.TukeyLoss(k=gate)
        )
        for _ in range(MAX_ITERATIONS):
            pairs, moved = correspondences(gate)
            if len(pairs) < MIN_CORRESPONDENCES:
                raise TdcrError(
                    f"{where}: only {len(pairs)} correspondences within {1e3 * gate:g} mm "
                    f"(needs {MIN_CORRESPONDENCES}): the cameras' clouds do not overlap there, "
                    "or cameras.yaml is further off than the gates reach"
                )
            moved_cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(moved))
            step = estimation.compute_transformation(
                moved_cloud, target_cloud, o3d.utility.Vector2iVector(pairs.astype(np.int32))
            )
            correction = step @ correction
            iterations += 1
            moved_m, turned_deg = pose_error(step, np.eye(4))
            if moved_m < CONVERGED_M and math.radians(turned_deg) < CONVERGED_RAD:
                break
        else:
            if step_number == len(GATES) - 1:
                raise TdcrError(
                    f"{where}: the ICP did not converge in {MAX_ITERATIONS} iterations at the "
                    f"{1e3 * gate:g} mm gate (its last step {1e3 * moved_m:.3g} mm, "
                    f"{turned_deg:.3g} deg)"
                )
    pairs, moved = correspondences(options.max_correspondence_distance)
    target_points = np.asarray(target_cloud.points)[pairs[:, 1]]
    target_normals = np.asarray(target_cloud.normals)[pairs[:, 1]]
    residual = ((moved[pairs[:, 0]] - target_points) * target_normals).sum(axis=1)
    return IcpResult(
        correction=correction,
        fitness=len(pairs) / len(src_all),
        inlier_rmse_mm=float(1e3 * np.sqrt(np.mean(residual**2))),
        correspondences=len(pairs),
        iterations=iterations,
        source_points=len(src_all),
        target_points=len(target_cloud.points),
    )


def _error_json(estimate: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    translation, rotation = pose_error(estimate, truth)
    return {"translation_mm": 1e3 * translation, "rotation_deg": rotation}


def register_cameras(
    raw_dir: str | Path,
    captures: pd.DataFrame,
    cameras: list[CameraRecord],
    options: RegistrationOptions,
    crop: BoundingBox,
    truth: Mapping[str, np.ndarray] | None = None,
    log: logging.Logger | None = None,
) -> dict[str, Any]:
    """registration.json: per camera the pose of cameras.yaml (``nominal_camera_to_robot``),
    the one ingestion uses (``camera_to_robot``: refined, or the nominal one exactly when
    registration is off and for the first camera), the correction between them, the ICP's
    residual, and, given the true poses (a simulation's), the misregistration before and
    after (translation mm: between the camera centres; rotation deg)."""
    log = log or logging.getLogger(__name__)
    began = time.perf_counter()
    reference = cameras[0]
    run = options.enabled and len(cameras) > 1
    selected = select_captures(captures, options.captures) if run else captures.iloc[:0]
    ids = [int(i) for i in selected["capture_id"]]
    result: dict[str, Any] = {
        "enabled": options.enabled,
        "reference_camera": reference.name,
        "frame": FRAME,
        "options": asdict(options),
        "captures": ids,
        "cameras": {},
    }
    clouds = (
        read_registration_clouds(raw_dir, selected, cameras, crop, options.voxel_size)
        if run
        else {}
    )
    for camera in cameras:
        nominal = camera.camera_to_robot
        entry: dict[str, Any] = {"nominal_camera_to_robot": nominal.tolist()}
        refined = nominal
        if run and camera is not reference:
            where = (
                f"registering camera {camera.name} to camera {reference.name} on captures "
                f"{_ids_text(ids)}"
            )
            fit = icp(clouds[reference.name], clouds[camera.name], options, where)
            refined = fit.correction @ nominal
            entry.update(
                fitness=fit.fitness,
                inlier_rmse_mm=fit.inlier_rmse_mm,
                correspondences=fit.correspondences,
                iterations=fit.iterations,
                points={"source": fit.source_points, "target": fit.target_points},
            )
            log.info(
                "camera %s: corrected by %.3f mm, %.4f deg; fitness %.3f, inlier RMSE %.3f mm, "
                "%d iterations",
                camera.name,
                *_error_json(refined, nominal).values(),
                fit.fitness,
                fit.inlier_rmse_mm,
                fit.iterations,
            )
        entry["camera_to_robot"] = refined.tolist()
        entry["correction"] = _error_json(refined, nominal)
        if truth is not None and camera.name in truth:
            entry["misregistration"] = {
                "before": _error_json(nominal, truth[camera.name]),
                "after": _error_json(refined, truth[camera.name]),
            }
        result["cameras"][camera.name] = entry
    result["seconds"] = time.perf_counter() - began
    return result


def read_registration(path: str | Path) -> dict[str, Any]:
    """registration.json, as :func:`register_cameras` wrote it."""
    try:
        data = json.loads(Path(path).read_text())
        if not isinstance(data.get("cameras"), dict):
            raise ValueError("no cameras")
    except (OSError, ValueError, AttributeError) as error:
        raise TdcrError(f"{path}: not a registration file ({error})") from None
    return data


def apply_registration(
    cameras: list[CameraRecord], registration: Mapping[str, Any], source: str
) -> list[CameraRecord]:
    """The cameras with the poses ingestion uses (``camera_to_robot`` of registration.json)."""
    entries = registration["cameras"]
    if set(entries) != {c.name for c in cameras}:
        raise TdcrError(
            f"{source}: registers cameras {sorted(entries)} but cameras.yaml has "
            f"{sorted(c.name for c in cameras)} (made for another raw directory?)"
        )
    return [
        replace(
            camera,
            camera_to_robot=check_rigid(
                entries[camera.name]["camera_to_robot"], f"{source}: cameras.{camera.name}"
            ),
        )
        for camera in cameras
    ]
