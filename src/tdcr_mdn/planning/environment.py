"""Environments for planning: a triangle mesh in the robot's base frame and which side of it is
free space.

A user's mesh (STL, OBJ, PLY; metres) comes with the robot's base pose in the mesh's frame and
``free_space: inside`` (a cavity the robot works in) or ``outside`` (obstacles around it). The
default is generated: :func:`chest_cavity`, a closed pleural-space-like volume at the scale of the
paper's robot, standing in for the paper's CT segmentation (not public): a curved chest wall with
rib ridges on one side, a lung surface bulging into the space on the other, the robot inserted
through the wall at the bottom. Inside/outside needs a watertight mesh, so every mesh is checked,
as are its vertices (finite, and spanning a size in metres).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr_mdn.errors import TdcrError

FREE_SPACE = ("inside", "outside")
# the largest side of a mesh's bounding box, m: an environment for a robot of tens of centimetres
# spans millimetres to metres; beyond these it is almost surely in other units (millimetres: 1000x)
EXTENT_RANGE_M = (1e-3, 10.0)


def pose_matrix(pose: dict[str, Any] | None) -> np.ndarray:
    """4x4 transform from ``{position: [x, y, z] (m), rotation_deg: [rx, ry, rz]}`` (extrinsic
    XYZ Euler angles, degrees); None is the identity."""
    matrix = np.eye(4)
    if pose is None:
        return matrix
    matrix[:3, :3] = Rotation.from_euler(
        "xyz", pose.get("rotation_deg", [0, 0, 0]), degrees=True
    ).as_matrix()
    matrix[:3, 3] = pose.get("position", [0, 0, 0])
    return matrix


@dataclass
class Environment:
    """A watertight triangle mesh in the robot's base frame (vertices (V, 3), m; triangles
    (T, 3) indices), which side is free space, and the base pose in the mesh's own frame."""

    vertices: np.ndarray
    triangles: np.ndarray
    free_space: str
    base_pose: np.ndarray
    source: str

    def __post_init__(self):
        import trimesh

        if self.free_space not in FREE_SPACE:
            raise TdcrError(
                f"{self.source}: free_space must be inside or outside, not {self.free_space!r}"
            )
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64)
        self.triangles = np.ascontiguousarray(self.triangles, dtype=np.int64)
        if len(self.triangles) == 0:
            raise TdcrError(f"{self.source}: the mesh has no triangles")
        finite = np.isfinite(self.vertices).all(axis=1)
        if not finite.all():
            raise TdcrError(
                f"{self.source}: {np.count_nonzero(~finite)} vertices are not finite "
                f"(the first is vertex {int(np.argmin(finite))})"
            )
        extent = float(np.ptp(self.vertices[np.unique(self.triangles)], axis=0).max())
        low, high = EXTENT_RANGE_M
        if not low <= extent <= high:
            raise TdcrError(
                f"{self.source}: the mesh spans {extent:.4g} m, outside [{low}, {high}] m: "
                "meshes are in metres (one in millimetres spans 1000 times its size)"
            )
        mesh = trimesh.Trimesh(self.vertices, self.triangles, process=False)
        if not mesh.is_watertight:
            open_edges = len(trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1))
            raise TdcrError(
                f"{self.source}: the mesh is not watertight ({open_edges} open edges), so its "
                f"inside and outside are undefined (free_space: {self.free_space})"
            )
        self._scene = None

    def _raycasting(self):
        if self._scene is None:
            from tdcr_mdn.native import import_open3d

            o3d = import_open3d()
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(
                o3d.core.Tensor(self.vertices.astype(np.float32)),
                o3d.core.Tensor(self.triangles.astype(np.uint32)),
            )
            self._scene = (o3d, scene)
        return self._scene

    def in_free_space(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: which points (N, 3), m, base frame, lie in free space (ray parity over
        three directions, majority vote)."""
        o3d, scene = self._raycasting()
        points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        if len(points) == 0:
            return np.zeros(0, dtype=bool)
        inside = scene.compute_occupancy(o3d.core.Tensor(points), nsamples=3).numpy() > 0.5
        return inside if self.free_space == "inside" else ~inside

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """(N,) float: each point's (N, 3; m, base frame) distance to the mesh, m, positive in
        free space and negative outside it (Open3D's signed distance, its sign by the same
        three-ray vote as :meth:`in_free_space`). 1-Lipschitz in the point."""
        o3d, scene = self._raycasting()
        points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        if len(points) == 0:
            return np.zeros(0)
        signed = scene.compute_signed_distance(o3d.core.Tensor(points), nsamples=3).numpy()
        signed = signed.astype(np.float64)
        return -signed if self.free_space == "inside" else signed

    def check_base(self) -> None:
        """TdcrError when the robot's base lies outside free space."""
        if not self.in_free_space(np.zeros((1, 3)))[0]:
            where = np.round(self.base_pose[:3, 3], 4).tolist()
            raise TdcrError(
                f"{self.source}: the robot's base (at {where} m in the mesh's frame) is not in "
                f"free space (free_space: {self.free_space})"
            )

    def in_mesh_frame(self, points: np.ndarray) -> np.ndarray:
        """Points (N, 3) from the base frame to the mesh's own frame."""
        return points @ self.base_pose[:3, :3].T + self.base_pose[:3, 3]

    def save(self, path: str | Path) -> None:
        """The mesh in its own frame as PLY (atomically)."""
        import trimesh

        from tdcr_mdn.io import atomic_file

        mesh = trimesh.Trimesh(self.in_mesh_frame(self.vertices), self.triangles, process=False)
        with atomic_file(path, "wb") as handle:
            handle.write(mesh.export(file_type="ply"))


def load_environment(
    path: str | Path,
    free_space: str,
    base_pose: dict[str, Any] | None,
    check_base: bool = True,
) -> Environment:
    """A user's mesh file (STL/OBJ/PLY, m) with the robot's base pose in its frame; TdcrError
    for a missing or unreadable file, vertices that are not finite or not in metres, a mesh that
    is not watertight, or (``check_base``) a base outside free space."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise TdcrError(f"{path}: no such mesh file")
    try:
        mesh = trimesh.load_mesh(path, process=False)
    except Exception as error:  # trimesh raises many kinds for unreadable files
        raise TdcrError(f"{path}: not a readable mesh ({type(error).__name__}: {error})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise TdcrError(f"{path}: not a triangle mesh")
    # merge the corners that STL repeats per triangle (watertightness is judged on shared ones);
    # processing drops non-finite vertices and their triangles, so it waits until they are named
    if np.isfinite(mesh.vertices).all():
        mesh.process()
    pose = pose_matrix(base_pose)
    inverse = np.linalg.inv(pose)
    vertices = np.asarray(mesh.vertices) @ inverse[:3, :3].T + inverse[:3, 3]
    environment = Environment(vertices, np.asarray(mesh.faces), free_space, pose, str(path))
    if check_base:
        environment.check_base()
    return environment


@dataclass(frozen=True)
class CavitySettings:
    """The generated chest cavity, in the robot's base frame (m): an ellipsoid of semi-axes
    ``semi_axes`` centred at ``centre``; a lung surface bulging up to ``lung_bulge`` into the
    space around ``lung_direction`` (from the centre; angular width ``lung_width`` rad), and
    opposite it the chest wall, with rib ridges of height ``rib_height`` every ``rib_spacing``
    along z; the seed jitters the lung's direction and the ribs' phase. ``subdivisions`` of the
    icosphere it is built from (20 * 4^n triangles); ``base_pose``: the robot's base in the
    cavity's own frame (``{position, rotation_deg}``; None: the identity, as the schema's
    default, so the one default here). The config's ``planning.environment.cavity`` holds
    the rest with their defaults (:meth:`from_config`)."""

    semi_axes: tuple[float, float, float]
    centre: tuple[float, float, float]
    lung_direction: tuple[float, float, float]
    lung_bulge: float
    lung_width: float
    rib_height: float
    rib_spacing: float
    subdivisions: int
    seed: int
    base_pose: dict[str, Any] | None = None

    @classmethod
    def from_config(
        cls, section: dict[str, Any], base_pose: dict[str, Any] | None = None
    ) -> CavitySettings:
        """The cavity of the config's ``planning.environment.cavity`` section (lists as
        tuples)."""
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in section.items()}
        return cls(**values, base_pose=base_pose)


def chest_cavity(settings: CavitySettings) -> Environment:
    """The generated pleural-space-like cavity (see :class:`CavitySettings`); free space is its
    inside. Star-shaped around its centre, so the displaced icosphere stays watertight and free
    of self-intersections."""
    import trimesh

    rng = np.random.default_rng(settings.seed)
    sphere = trimesh.creation.icosphere(subdivisions=settings.subdivisions)
    u = np.asarray(sphere.vertices)
    a, b, c = settings.semi_axes
    radius = 1.0 / np.sqrt((u[:, 0] / a) ** 2 + (u[:, 1] / b) ** 2 + (u[:, 2] / c) ** 2)
    centre = np.asarray(settings.centre)
    lung = np.asarray(settings.lung_direction, dtype=float) + rng.normal(0.0, 0.05, 3)
    lung /= np.linalg.norm(lung)
    angle = np.arccos(np.clip(u @ lung, -1.0, 1.0))
    bulge = np.exp(-0.5 * (angle / settings.lung_width) ** 2)
    # the chest wall faces the lung: rib ridges, horizontal bands along z, on the far side
    wall_direction = -np.array([lung[0], lung[1], 0.0]) / max(np.hypot(lung[0], lung[1]), 1e-9)
    wall = np.clip(2.0 * (u @ wall_direction), 0.0, 1.0) ** 2
    heights = centre[2] + radius * u[:, 2]
    phase = rng.uniform(0, 2 * np.pi)
    ridge = np.cos(2 * np.pi * heights / settings.rib_spacing + phase).clip(0.0) ** 2
    inward = settings.rib_height * wall * ridge + settings.lung_bulge * bulge
    radius = np.maximum(radius - inward, 0.2 * radius)
    vertices = centre + radius[:, None] * u
    environment = Environment(
        vertices,
        np.asarray(sphere.faces),
        "inside",
        pose_matrix(settings.base_pose),
        f"generated chest cavity (seed {settings.seed})",
    )
    environment.check_base()
    return environment
