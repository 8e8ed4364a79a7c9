"""REST API that runs a PnR recovery, watches stage detectors and escalates to a human."""
