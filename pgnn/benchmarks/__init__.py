"""Measurements behind ``python -m pgnn.bench``: speed and memory figures, never pass/fail tests."""
