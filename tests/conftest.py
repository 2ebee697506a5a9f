"""Shared fixtures: the repository layout, the paper's robot, and small spec builders."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

from tdcr_mdn.robot import CosseratRod, load_robot_spec, robot_spec_from_dict

REPO = Path(__file__).resolve().parents[1]
PAPER_ROBOT = REPO / "config" / "robot.yaml"

BACKBONE = {
    "length": 0.2,
    "ds": 0.005,
    "outer_radius": 0.003,
    "inner_radius": 0.0,
    "youngs_modulus": 9.1e7,
    "poisson_ratio": 0.3,
}


def spec_dict(tendons: list[dict], **backbone) -> dict:
    """A spec in the YAML format with the paper's backbone (overridable) and 9 disks."""
    return {
        "backbone": {**BACKBONE, **backbone},
        "disks": {"count": 9, "radius": 0.015, "thickness": 0.003},
        "tendons": copy.deepcopy(tendons),
    }


def straight_tendon(angle: float = 0.0, distance: float = 0.008, max_tension: float = 50.0):
    return {
        "angle": [angle],
        "distance": [distance],
        "displacement_limits": [-0.02, 0.04],
        "max_tension": max_tension,
    }


@pytest.fixture(scope="session")
def paper_spec():
    return load_robot_spec(PAPER_ROBOT)


@pytest.fixture(scope="session")
def paper_rod(paper_spec):
    return CosseratRod(paper_spec)


def rod_from(tendons: list[dict], **backbone) -> CosseratRod:
    return CosseratRod(robot_spec_from_dict(spec_dict(tendons, **backbone), "<test spec>"))
