"""The tumble problem on a set of static windows: what is observed, what is fitted, and checks.

A :class:`Design` holds the windows of one tumble fit, whether their
orientation is known (a rig: 12 coefficients, three equations per window) or
not (the field's magnitude only: 9 coefficients in the ``sensor-x-xy`` gauge,
one equation per window), the optional bias-drift nuisance terms
(:class:`BiasDrift`) and the sensor's reference field
(:class:`~calibfit.core.sensor.FieldReference`). Everything the solvers, the
outlier test and the covariance need is evaluated here: the whitened
residuals and their Jacobian (the design matrix of the linearised problem),
the residuals in the field's residual unit, and the Fisher information.

:func:`check_identifiable` refuses, before any solving, designs that cannot
determine the coefficients, naming the ones left open.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.errors import IdentifiabilityError
from calibfit.core.sensor import GRAVITY, FieldReference
from calibfit.fit.fisher import (
    FREE_KNOWN,
    FREE_UNKNOWN,
    check_covariances,
    fisher,
    undetermined,
)
from calibfit.windows.static import StaticWindow

__all__ = [
    "BiasDrift",
    "Design",
    "check_identifiable",
    "is_known",
    "magnitudes",
    "stack",
]

_Arrays = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


def stack(windows: Sequence[StaticWindow]) -> _Arrays:
    """Raw means (W, 3), their covariances (W, 3, 3), B_D (W, 3), field magnitudes (W,).

    The one place the fit reads what a window observes: the field's
    magnitude is the window's ``g_local`` (for the accelerometer, local
    gravity) and its direction, on a rig, ``reference``.
    """
    means = np.array([w.mean for w in windows])
    covs = np.array([w.cov_mean for w in windows])
    bd = np.array([w.b_d for w in windows])
    g = np.array([w.g_local for w in windows])
    return means, covs, bd, g


def field_vectors(windows: Sequence[StaticWindow]) -> NDArray[np.float64]:
    """The reference field of every window, ``g_local · reference``, shape (W, 3)."""
    return np.array([w.g_local * w.reference for w in windows])


def is_known(windows: Sequence[StaticWindow], orientation: str) -> bool:
    """Whether the fit uses the windows' reference directions (``TumbleOptions.orientation``).

    Raises
    ------
    IdentifiabilityError
        ``'known'`` asked but a window has no reference.
    """
    have = [w.reference is not None for w in windows]
    if orientation == "known":
        if not all(have):
            raise IdentifiabilityError(
                "orientation 'known' asked, but some windows have no reference row",
                file=windows[0].source or None,
                recording=windows[0].recording,
                field="reference",
            )
        return True
    if orientation == "unknown":
        return False
    return bool(have) and all(have)


def _nominal(windows: Sequence[StaticWindow]) -> NDArray[np.float64]:
    """A rough coefficient guess from the raw spread, for design checks."""
    means, _, bd, g = stack(windows)
    lo, hi = means.min(axis=0), means.max(axis=0)
    half = (hi - lo) / 2
    scale = np.median(half) / np.mean(g) if np.any(half > 0) else 1.0
    sign = np.array(windows[0].scale_sign)
    values = np.zeros(12)
    values[6:9] = sign * max(scale, 1e-12)
    values[9:12] = (hi + lo) / 2 - bd[0]
    return values


def magnitudes(values: NDArray[np.float64], field: FieldReference = GRAVITY) -> NDArray[np.float64]:
    """Typical magnitude of each coefficient: 1 for M, ``|S|`` for S, ``|S|·nominal`` for B."""
    s = np.abs(values[6:9]).mean()
    mag = np.ones(12)
    mag[0:6] = 1.0
    mag[6:9] = s
    mag[9:12] = s * field.nominal
    return mag


def _too_few(windows: Sequence[StaticWindow], known: bool) -> IdentifiabilityError | None:
    n_unknown = 12 if known else 9
    need = 4 if known else 9
    count = len({tuple(np.round(w.reference, 6)) for w in windows}) if known else len(windows)
    if count >= need:
        return None
    what = "distinct orientations" if known else "static windows"
    return IdentifiabilityError(
        f"too few poses: {count} {what} for {n_unknown} unknowns "
        f"({'known' if known else 'unknown'} orientation needs at least {need}; "
        f"{'12–26' if known else '12–40'} well spread are better)",
        file=(windows[0].source or None) if windows else None,
        recording=windows[0].recording if windows else None,
        field="pose" if known and windows else None,
    )


def check_identifiable(
    windows: Sequence[StaticWindow], known: bool, *, field: FieldReference = GRAVITY
) -> None:
    """Refuse a design that cannot determine the coefficients.

    Parameters
    ----------
    windows : sequence of StaticWindow
    known : bool
        Known orientation (12 unknowns, 3 equations per window) or unknown
        (9 unknowns, one equation per window).
    field : FieldReference
        The sensor's reference field (sets the bias scale).

    Raises
    ------
    IdentifiabilityError
        Too few windows, or directions that leave coefficients undetermined
        (all in one plane, an axis never loaded); names them.
    """
    few = _too_few(windows, known)
    if few is not None:
        raise few
    check_covariances(windows)  # also when called on its own
    values = _nominal(windows)
    means, covs, bd, _g = stack(windows)
    if known:
        F = fisher(values, means, covs, g_ref=field_vectors(windows))
        free = FREE_KNOWN
    else:
        # normalised directions from the rough centre stand in for the unknown ones
        F = fisher(values, means, covs, b_d=bd)
        free = FREE_UNKNOWN
    if np.all(np.isfinite(F)):
        names = undetermined(F, free, magnitudes(values, field), rtol=1e-8)
    else:  # e.g. every window the same raw mean: no direction at all to normalise
        names = [model.COEFF_NAMES[i] for i in free]
    if names:
        raise IdentifiabilityError(
            f"degenerate design: the {len(windows)} poses cannot determine "
            f"{', '.join(names)} (directions all in one plane, or an axis never loaded; "
            "add poses that tilt every axis up and down)",
            file=windows[0].source or None,
            recording=windows[0].recording,
            field="pose",
        )


@dataclass(frozen=True)
class BiasDrift:
    """Linear bias-drift nuisance terms: one 3-vector per recording with ≥ 2 windows.

    Attributes
    ----------
    mode : str
        ``TumbleOptions.bias_drift``: 'none' or 'linear'.
    keys : tuple of (str, str)
        ``(source, recording)`` of each drift term.
    centres : tuple of float
        Reference time of each (its first window's first sample), s.
    """

    mode: str
    keys: tuple[tuple[str, str], ...]
    centres: tuple[float, ...]

    @property
    def n(self) -> int:
        """Number of drift parameters (3 per recording)."""
        return 3 * len(self.keys)

    @staticmethod
    def of(windows: Sequence[StaticWindow], mode: str) -> BiasDrift:
        """The drift terms ``mode`` asks for on ``windows``."""
        if mode == "none":
            return BiasDrift(mode, (), ())
        if mode != "linear":
            raise ValueError(f"bias_drift must be 'none' or 'linear', not {mode!r}")
        groups: dict[tuple[str, str], list[float]] = {}
        for w in windows:
            groups.setdefault((w.source, w.recording), []).append(0.5 * (w.t_start + w.t_stop))
        keys = tuple(k for k, t in groups.items() if len(t) >= 2 and np.ptp(t) > 0)
        # reference time: the first window's first sample, so B is the bias at the start of
        # the recording (a walk's truth is where it started; see docs/fitting.md)
        starts: dict[tuple[str, str], float] = {}
        for w in windows:
            k = (w.source, w.recording)
            starts[k] = min(starts.get(k, np.inf), w.t_start)
        return BiasDrift(mode, keys, tuple(starts[k] for k in keys))

    def design(self, windows: Sequence[StaticWindow]) -> tuple[NDArray[np.int64], NDArray]:
        """Drift term index (−1: none) and time from its centre, s, of each window."""
        pos = {k: i for i, k in enumerate(self.keys)}
        idx = np.array([pos.get((w.source, w.recording), -1) for w in windows], dtype=np.int64)
        dt = np.array([0.5 * (w.t_start + w.t_stop) - self.centres[i] if i >= 0 else 0.0
                       for w, i in zip(windows, idx, strict=True)])  # fmt: skip
        return idx, dt

    def offsets(self, windows: Sequence[StaticWindow], drift: NDArray) -> NDArray[np.float64]:
        """``δ·(t − t̄)`` of each window, raw units, shape (W, 3)."""
        idx, dt = self.design(windows)
        d = np.asarray(drift, dtype=float).reshape(-1, 3)
        out = np.zeros((len(windows), 3))
        has = idx >= 0
        out[has] = d[idx[has]] * dt[has, None]
        return out


@dataclass(frozen=True)
class Design:
    """One tumble problem: the windows, the orientation mode, drift terms and field.

    Attributes
    ----------
    windows : tuple of StaticWindow
    known : bool
        Known orientation (reference directions used).
    drift : BiasDrift
    field : FieldReference
    extra : tuple of float, or None
        Raw-unit covariances added to the windows' (9 numbers per window,
        row-major): the extra scatter of :mod:`calibfit.fit.scatter`; None for none.
    """

    windows: tuple[StaticWindow, ...]
    known: bool
    drift: BiasDrift
    field: FieldReference = GRAVITY
    extra: tuple[float, ...] | None = None

    @staticmethod
    def of(windows: Sequence[StaticWindow], known: bool, bias_drift: str,
           field: FieldReference = GRAVITY, extra: tuple[float, ...] | None = None) -> Design:
        """The design of ``windows`` with the drift terms ``bias_drift`` asks for."""
        windows = tuple(windows)
        return Design(windows, known, BiasDrift.of(windows, bias_drift), field, extra)

    def without(self, i: int) -> Design:
        """The same design with ``windows[i]`` left out (its drift terms re-derived)."""
        rest = tuple(w for j, w in enumerate(self.windows) if j != i)
        extra = None if self.extra is None else self.extra[: 9 * i] + self.extra[9 * i + 9 :]
        return Design.of(rest, self.known, self.drift.mode, self.field, extra)

    def with_extra(self, cov: NDArray[np.float64] | None) -> Design:
        """The same windows with ``cov`` (raw units; (3, 3) for all, or (W, 3, 3)) added."""
        extra = None
        if cov is not None:
            full = np.broadcast_to(np.asarray(cov, float), (len(self.windows), 3, 3))
            extra = tuple(float(x) for x in full.reshape(-1))
        return Design(self.windows, self.known, self.drift, self.field, extra)

    @property
    def q(self) -> int:
        """Equations per window: 3 (known orientation) or 1 (the norm)."""
        return 3 if self.known else 1

    @property
    def n_coefficients(self) -> int:
        """Fitted coefficients: 12, or 9 in the sensor-x-xy gauge."""
        return 12 if self.known else 9

    @property
    def dof(self) -> int:
        """Degrees of freedom: equations less coefficients and drift terms."""
        return self.q * len(self.windows) - self.n_coefficients - self.drift.n

    @property
    def free(self) -> list[int]:
        """Indices of the fitted parameters among the 12 coefficients and the drift terms."""
        return [*(FREE_KNOWN if self.known else FREE_UNKNOWN),
                *range(12, 12 + self.drift.n)]  # fmt: skip

    @cached_property
    def arrays(self) -> _Arrays:
        """:func:`stack` of the windows (their covariances with :attr:`extra` added)."""
        means, covs, bd, g = stack(self.windows)
        if self.extra is not None:
            covs = covs + np.array(self.extra).reshape(-1, 3, 3)
        return means, covs, bd, g

    def scales(self, values: NDArray[np.float64]) -> NDArray[np.float64]:
        """Typical magnitude of every parameter: coefficients, and 1 residual unit/s for a drift."""
        per_unit = np.abs(values[6:9]).mean() * self.field.residual_scale
        return np.concatenate([magnitudes(values, self.field), np.full(self.drift.n, per_unit)])

    def check(self) -> None:
        """Refuse a design that cannot determine its coefficients (:func:`check_identifiable`)."""
        check_identifiable(self.windows, self.known, field=self.field)
