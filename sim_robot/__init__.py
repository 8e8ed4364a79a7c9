"""The MuJoCo stand-in for the Ghost robot: same keys, rates and units as the hardware."""
