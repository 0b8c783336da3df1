"""Static windows: a recording reduced to its static holds.

Window statistics (mean, covariance of the mean with batch-means inflation)
and static detection from the data when no pose labels are given. Imports
only :mod:`calibfit.core` and :mod:`calibfit.io`.
"""
