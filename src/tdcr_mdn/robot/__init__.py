"""The robot: its spec (geometry, material, tendon routing) and its Cosserat rod statics."""

from tdcr_mdn.robot.cosserat import CosseratRod, RobotShape
from tdcr_mdn.robot.spec import RobotSpec, Tendon, load_robot_spec, robot_spec_from_dict

__all__ = [
    "CosseratRod",
    "RobotShape",
    "RobotSpec",
    "Tendon",
    "load_robot_spec",
    "robot_spec_from_dict",
]
