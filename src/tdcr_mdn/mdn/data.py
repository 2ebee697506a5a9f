"""Training data from the processed dataset: per-configuration point ranges, scaling, batches.

Inputs are scaled from the tendon limits to [-1, 1]; points are moved to a normalised workspace
frame (centred on the training points' mean, divided per axis by their standard deviation).
A density in metres follows from one in the normalised frame by subtracting sum(log scale).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tdcr_mdn.capture.protocol import displacement_columns
from tdcr_mdn.errors import TdcrError
from tdcr_mdn.ingest.dataset import read_dataset


@dataclass(frozen=True)
class Normalisation:
    """Input limits (M, 2), m; point centre (3,) and per-axis scale (3,), m."""

    limits: np.ndarray
    centre: np.ndarray
    scale: np.ndarray

    def inputs(self, displacements: np.ndarray) -> np.ndarray:
        lo, hi = self.limits[:, 0], self.limits[:, 1]
        return 2.0 * (np.asarray(displacements, dtype=np.float64) - lo) / (hi - lo) - 1.0

    def points(self, xyz: np.ndarray) -> np.ndarray:
        return (np.asarray(xyz, dtype=np.float64) - self.centre) / self.scale

    @property
    def log_jacobian(self) -> float:
        """log-density in metres = log-density normalised - this (nats)."""
        return float(np.log(self.scale).sum())

    def to_json(self) -> dict:
        return {
            "limits": self.limits.tolist(),
            "centre": self.centre.tolist(),
            "scale": self.scale.tolist(),
        }

    @classmethod
    def from_json(cls, data: dict) -> Normalisation:
        return cls(
            np.array(data["limits"], dtype=float),
            np.array(data["centre"], dtype=float),
            np.array(data["scale"], dtype=float),
        )


@dataclass
class ConfigurationPoints:
    """Configurations (C, M) displacements, m, and their points as contiguous ranges of one
    (P, 3) array: points[start[c] : start[c] + count[c]] belong to configuration c."""

    config_ids: np.ndarray
    displacements: np.ndarray
    points: np.ndarray
    start: np.ndarray
    count: np.ndarray

    def __len__(self) -> int:
        return len(self.config_ids)

    def subset(self, rows: np.ndarray) -> ConfigurationPoints:
        return ConfigurationPoints(
            self.config_ids[rows],
            self.displacements[rows],
            self.points,
            self.start[rows],
            self.count[rows],
        )

    def sample(
        self, rows: np.ndarray, per_configuration: int, rng: np.random.Generator
    ) -> np.ndarray:
        """(len(rows), per_configuration, 3) points drawn uniformly (with replacement) from each
        configuration's cloud."""
        offsets = np.floor(
            rng.random((len(rows), per_configuration)) * self.count[rows][:, None]
        ).astype(np.int64)
        return self.points[self.start[rows][:, None] + offsets]


def load_split(folder: str | Path, split: str | None) -> tuple[ConfigurationPoints, dict]:
    """The configurations of one split ("train" / "test", None for all) with their points, and
    the dataset's metadata. TdcrError for an empty or mis-shaped dataset."""
    configurations, points, metadata = read_dataset(folder)
    n = metadata.get("n_tendons")
    columns = displacement_columns(int(n)) if isinstance(n, int) and n > 0 else []
    missing = [c for c in ["config_id", "split", *columns] if c not in configurations]
    if not columns or missing:
        raise TdcrError(
            f"{folder}: configurations.parquet lacks {missing or 'd1..dM'} "
            f"(dataset.json says n_tendons = {n})"
        )
    missing = [c for c in ("config_id", "capture_id", "x", "y", "z") if c not in points]
    if missing:
        raise TdcrError(f"{folder}: points.parquet lacks columns {missing}")
    if split is not None:
        configurations = configurations[configurations["split"] == split]
    if configurations.empty:
        raise TdcrError(f"{folder}: no configuration in split {split!r}")
    points = points[points["config_id"].isin(configurations["config_id"])]
    if points.empty:
        raise TdcrError(f"{folder}: the {split or 'whole'} split has no points")
    points = points.sort_values("config_id", kind="stable")
    ids, start, count = np.unique(
        points["config_id"].to_numpy(), return_index=True, return_counts=True
    )
    by_id = configurations.set_index("config_id").loc[ids]
    data = ConfigurationPoints(
        config_ids=ids,
        displacements=by_id[columns].to_numpy(dtype=np.float64),
        points=points[["x", "y", "z"]].to_numpy(dtype=np.float32),
        start=start.astype(np.int64),
        count=count.astype(np.int64),
    )
    return data, metadata


def fit_normalisation(data: ConfigurationPoints, limits: np.ndarray) -> Normalisation:
    xyz = data.points.astype(np.float64)
    scale = xyz.std(axis=0)
    if np.any(scale <= 0) or not np.all(np.isfinite(scale)):
        raise TdcrError("the training points have no spread on some axis: cannot normalise")
    return Normalisation(np.asarray(limits, dtype=float), xyz.mean(axis=0), scale)


def robot_limits(metadata: dict) -> np.ndarray:
    """(M, 2) displacement limits of the robot spec stored in dataset.json."""
    tendons = metadata.get("robot", {}).get("tendons")
    if not tendons:
        raise TdcrError("dataset.json holds no robot spec (robot.tendons)")
    return np.array([t["displacement_limits"] for t in tendons], dtype=float)


def validation_split(n: int, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(train rows, validation rows): a seeded share of the training configurations."""
    n_val = max(1, round(fraction * n))
    if n_val >= n:
        raise TdcrError(
            f"train.validation_fraction: {fraction} of {n} training configurations "
            "leaves none to train on"
        )
    order = np.random.default_rng([seed, 0xFA1]).permutation(n)
    return np.sort(order[n_val:]), np.sort(order[:n_val])
