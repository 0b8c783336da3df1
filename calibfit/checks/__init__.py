"""Checks of a calibration against data it did not see.

Validation on held-out recordings, hold-out and cross-validation, and the
navigation chain (drift before and after calibration).
"""
