"""Runs FTACT/ACT checkpoints against live observations and streams joint commands."""
