"""MJCF of the Ghost robot, the table and the bottles, composed per scenario."""
