"""The robot's body for clients, built from the description the robot publishes
(robot/{rid}/description): forward kinematics, IK and limits. Nothing here knows the
simulator; offline tools with no robot to ask use the description cached in
`ghost.json` (a test keeps it equal to what the sim robot answers)."""

from services.robot_model.ik import ToolIK, down_rotation
from services.robot_model.model import RobotModel, cached_description, fetch_description

__all__ = ["RobotModel", "ToolIK", "cached_description", "down_rotation", "fetch_description"]
