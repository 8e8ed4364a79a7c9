"""VR teleop bridge: controller pose and buttons -> IK -> joint commands."""
