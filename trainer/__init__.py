"""Trains FTACT and the ACT baseline with lerobot and evaluates them in simulation."""
