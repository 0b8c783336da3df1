"""Outputs: what a calibration becomes for its users.

Export targets (one module each, with the firmware's own path as a loss
model), report rendering (HTML, PDF, text) and fleet tables.
"""
