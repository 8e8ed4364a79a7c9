"""Records sessions to MCAP; inspects, repairs, replays and converts them to LeRobotDataset."""
