"""VR teleop: the bridge (VrInput -> IK -> JointCommand) and the scripted operator."""
