"""The planning environment and endpoints from the workflow config's ``planning`` section
(the planner's settings: :meth:`tdcr_mdn.planning.stage.PlanningStageSettings.from_config`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from tdcr_mdn.planning.environment import (
    CavitySettings,
    Environment,
    chest_cavity,
    load_environment,
)
from tdcr_mdn.planning.prm import check_endpoint_limits


def environment_from_config(section: dict[str, Any], mesh: str | None = None) -> Environment:
    """The user's mesh (``mesh``, or the section's) with its base pose and free side, or the
    generated chest cavity."""
    env = section["environment"]
    mesh = mesh or env["mesh"]
    if mesh:
        return load_environment(mesh, env["free_space"], env["base_pose"])
    return chest_cavity(CavitySettings.from_config(env["cavity"], env["base_pose"]))


def check_endpoints(
    section: dict[str, Any], limits: np.ndarray, max_total_pull: float | None
) -> None:
    """TdcrError unless the section's start and goal each hold one displacement per tendon
    within the (M, 2) limits and the data's total-pull cap ``max_total_pull``, m (whether they
    are in free space needs the trained model)."""
    for name in ("start", "goal"):
        check_endpoint_limits(name, section[name], limits, max_total_pull)
