"""The paper's collection protocol (Sec. 3): a grid of target configurations in tendon space,
several random start configurations per target, a straight line from start to target, a
capture on arrival. The plan is one table with a row per capture; shards (collection sessions)
can be simulated, or recorded, independently.
"""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd

from tdcr_mdn.errors import TdcrError
from tdcr_mdn.robot import RobotSpec


def displacement_columns(n_tendons: int, prefix: str = "d") -> list[str]:
    """``d1 ... dM`` (targets) or, with prefix ``start_d``, the start configuration's."""
    return [f"{prefix}{i + 1}" for i in range(n_tendons)]


def configuration_grid(
    spec: RobotSpec, levels: int | list[int], max_total_pull: float | None = None
) -> np.ndarray:
    """(N, M) target displacements, m: every tendon on ``levels`` evenly spaced values between
    its limits, keeping the configurations whose summed positive displacement is at most
    ``max_total_pull`` (pulling every tendon at once only compresses the robot and saturates
    the tendons, so such configurations say little about the kinematics)."""
    m = spec.n_tendons
    levels = [levels] * m if isinstance(levels, int) else list(levels)
    if len(levels) != m:
        raise TdcrError(f"simulation.grid.levels: expected 1 or {m} values, got {len(levels)}")
    if any(n < 1 for n in levels):
        raise TdcrError(f"simulation.grid.levels: {levels} must all be >= 1")
    limits = spec.displacement_limits
    axes = [
        np.linspace(lo, hi, n) if n > 1 else np.array([(lo + hi) / 2])
        for (lo, hi), n in zip(limits, levels, strict=True)
    ]
    grid = np.array(list(itertools.product(*axes)), dtype=float)
    if max_total_pull is not None:
        grid = grid[np.clip(grid, 0.0, None).sum(axis=1) <= max_total_pull + 1e-12]
    if len(grid) == 0:
        raise TdcrError(
            f"simulation.grid: no configuration has a total pull <= {max_total_pull} m "
            f"with levels {levels}"
        )
    return grid


def plan_captures(
    spec: RobotSpec, grid: np.ndarray, starts_per_configuration: int, shards: int, seed: int
) -> pd.DataFrame:
    """One row per capture: capture_id, config_id, start_id, shard, order (position within its
    shard's session), d1..dM (target, m), start_d1..start_dM (start, m).

    Configurations go to shards round-robin, so every session spans the whole grid; within a
    session the configurations come in a seeded random order, each with its starts in turn.
    """
    if starts_per_configuration < 1:
        raise TdcrError("simulation.starts_per_configuration must be >= 1")
    if not 1 <= shards <= len(grid):
        raise TdcrError(
            f"simulation.shards: {shards} must be between 1 and the {len(grid)} configurations"
        )
    rng = np.random.default_rng([seed, 0xC0FFEE])
    m = spec.n_tendons
    limits = spec.displacement_limits
    n_configs = len(grid)
    starts = rng.uniform(limits[:, 0], limits[:, 1], size=(n_configs, starts_per_configuration, m))
    rows = []
    for shard in range(shards):
        configs = np.arange(shard, n_configs, shards)
        configs = configs[rng.permutation(len(configs))]
        order = 0
        for config_id in configs:
            for start_id in range(starts_per_configuration):
                rows.append((config_id, start_id, shard, order))
                order += 1
    rows.sort()  # capture ids in (config, start) order, independent of the shard layout
    table = pd.DataFrame(rows, columns=["config_id", "start_id", "shard", "order"])
    table.insert(0, "capture_id", np.arange(len(table), dtype=np.int64))
    targets = grid[table["config_id"].to_numpy()]
    start_values = starts[table["config_id"].to_numpy(), table["start_id"].to_numpy()]
    for i, column in enumerate(displacement_columns(m)):
        table[column] = targets[:, i]
    for i, column in enumerate(displacement_columns(m, "start_d")):
        table[column] = start_values[:, i]
    return table.astype(
        {"config_id": np.int64, "start_id": np.int64, "shard": np.int64, "order": np.int64}
    )
