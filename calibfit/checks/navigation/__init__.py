"""The seed's navigation chain: NED rotation, gravity removal, trapezoidal integration, drift.

Conventions (the seed page's, and the ``attitude`` dataset's):

- The orientation matrix ``C`` takes North-East-Down vectors into the
  platform frame: ``A = C·f_NED``, hence ``f_NED = Cᵀ·A``.
- Yaw ψ, pitch θ, roll φ are the aerospace 3-2-1 sequence:
  ``C = Rx(φ)·Ry(θ)·Rz(ψ)`` with the frame (passive) rotations
  ``Rz(ψ) = [[cψ, sψ, 0], [−sψ, cψ, 0], [0, 0, 1]]`` and so on; equivalently
  ``Cᵀ = Rz(ψ)·Ry(θ)·Rx(φ)`` with active rotations (body to NED).
- Quaternions are scalar first ``[w, x, y, z]``, Hamilton product, and rotate
  body (platform) vectors into NED: ``v_NED = q ⊗ v_body ⊗ q*``. So the
  quaternion's rotation matrix ``R(q)`` is ``Cᵀ`` and ``C = R(q)ᵀ``.
  ``q = q_z(ψ) ⊗ q_y(θ) ⊗ q_x(φ)`` for the 3-2-1 angles.
- At rest, level, z down: ``A = C·[0, 0, −g] = [0, 0, −g]``; the linear
  acceleration is ``a_NED = f_NED + [0, 0, g]``.
- Integration is the seed's trapezoidal rule with the real time steps,
  ``V_t = V_{t−1} + Δt_t·(A_t + A_{t−1})/2``, ``P_t = P_{t−1} + Δt_t·(V_t + V_{t−1})/2``,
  ``Δt_t = t_t − t_{t−1}``.

Modules: :mod:`~calibfit.checks.navigation.attitude` (the orientation
representations and levelling), :mod:`~calibfit.checks.navigation.chain` (the
chain itself) and :mod:`~calibfit.checks.navigation.drift` (the drift check
of ``calibfit validate --attitude``).
"""

from calibfit.checks.navigation.attitude import (
    attitude_from_specific_force,
    dcm_from_quaternion,
    dcm_from_ypr,
    orientation_matrix,
    quaternion_from_dcm,
    ypr_from_dcm,
)
from calibfit.checks.navigation.chain import (
    NavigationSolution,
    integrate_trapezoid,
    navigate,
    noise_drift_sigma,
    remove_gravity,
    to_ned,
)
from calibfit.checks.navigation.drift import (
    ATTITUDE_SOURCES,
    DriftPoint,
    DriftResult,
    DriftSegment,
    drift_check,
    format_drift,
    read_navigation_truth,
)

__all__ = [
    "ATTITUDE_SOURCES",
    "DriftPoint",
    "DriftResult",
    "DriftSegment",
    "NavigationSolution",
    "attitude_from_specific_force",
    "dcm_from_quaternion",
    "dcm_from_ypr",
    "drift_check",
    "format_drift",
    "integrate_trapezoid",
    "navigate",
    "noise_drift_sigma",
    "orientation_matrix",
    "quaternion_from_dcm",
    "read_navigation_truth",
    "remove_gravity",
    "to_ned",
    "ypr_from_dcm",
]
