"""Fitting: from static windows to coefficients with their uncertainty.

Tumble fits (known and unknown orientation), Fisher information, the joint
and two-stage thermal fits and MCMC. Imports only the layers below it
(:mod:`calibfit.windows`, :mod:`calibfit.io`, :mod:`calibfit.core`).
"""
