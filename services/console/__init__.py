"""The operator console: views, handover inbox, keyboard/gamepad/WebXR teleop, sessions."""
