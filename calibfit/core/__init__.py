"""The lowest layer: what every other layer speaks.

The seed's model (forward, inverse, the cubic in ΔT, K ⇄ M, S), the
:class:`~calibfit.core.calibration.Calibration` and
:class:`~calibfit.core.recording.Recording` types, option types, errors and
warnings, gravity, and the few statistics the fits share. Nothing here imports
another layer of calibfit.
"""
