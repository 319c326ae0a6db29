"""Bringing a robot up: calibration and the wiring check."""
