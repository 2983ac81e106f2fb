"""Simulated plant of the omnidirectional robot and the closed-loop tools."""
