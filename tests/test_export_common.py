"""Shared cases of the export tests, and tests of the loss machinery itself."""

from __future__ import annotations

import numpy as np
import pytest

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.outputs.export._common import MG
from calibfit.outputs.export._loss import G0, compute_loss, sphere_directions

#: float32 unit roundoff.
U32 = 2.0**-24
#: Nominal scale of the simulated digital accelerometer, counts per m/s² (±16 g, 16 bit).
K_NOMINAL = 208.8


def make_terms(
    rng: np.random.Generator,
    *,
    misalignment: bool = True,
    scale_tempco: bool = True,
    bias_tempco: bool = True,
    m_tempco: bool = True,
) -> np.ndarray:
    """Realistic terms: |S| ≈ 208.8 counts per m/s² (negative), bias tens of counts."""
    t = np.zeros((12, 4))
    if misalignment:
        t[0:6, 0] = rng.normal(0, 1e-3, 6)
        if m_tempco:
            t[0:6, 1] = rng.normal(0, 2e-6, 6)
    s0 = -K_NOMINAL * (1 + rng.normal(0, 0.01, 3))
    t[6:9, 0] = s0
    if scale_tempco:
        t[6:9, 1] = s0 * rng.normal(0, 150e-6, 3)
        t[6:9, 2] = s0 * rng.normal(0, 1e-6, 3)
    t[9:12, 0] = rng.normal(0, 30, 3)
    if bias_tempco:
        t[9:12, 1] = rng.normal(0, 0.2, 3)  # ≈ 0.1 mg/°C
        t[9:12, 2] = rng.normal(0, 2e-3, 3)
        t[9:12, 3] = rng.normal(0, 2e-5, 3)
    return t


def make_cal(
    seed: int = 0,
    *,
    raw_units: str = "counts",
    b_d: float = 32768.0,
    valid: tuple[float, float] | None = (-40.0, 85.0),
    **kw: bool,
) -> Calibration:
    """A Calibration built directly (no fit), reproducible from ``seed``."""
    rng = np.random.default_rng(seed)
    terms = make_terms(rng, **kw)
    std = np.abs(terms) * 1e-3 + 1e-12
    return Calibration(
        sensor_id=f"UNIT-{seed:04d}",
        raw_units=raw_units,
        frame="reference",
        b_d=np.full(3, b_d),
        terms=terms,
        std=std,
        uncertainty_method="laplace",
        covariance=np.diag(std.ravel() ** 2),
        valid_temperature_c=valid,
        fit={"poses": 26},
        provenance={"calibfit_version": "test", "seed": seed},
    )


def test_sphere_directions_are_unit_and_spread():
    d = sphere_directions(2000)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, rtol=1e-12)
    # no direction is farther than the lattice spacing from its nearest neighbour
    gap = np.sqrt(4 * np.pi / 2000)
    probe = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [-1, 0, 0]], dtype=float)
    assert np.all(np.max(probe @ d.T, axis=1) > np.cos(gap))


def test_loss_of_the_model_itself_is_zero():
    cal = make_cal(1)
    loss = compute_loss(cal, lambda raw, t: model.forward(raw, cal.terms, t, cal.b_d))
    assert loss.worst_mg < 1e-9
    assert loss.temperatures_c == (-40.0, 85.0)


def test_loss_of_a_pure_offset_is_that_offset():
    cal = make_cal(2)
    shift = np.array([0.0, 3.0 * MG, 4.0 * MG])  # 5 mg in norm, in every orientation
    loss = compute_loss(cal, lambda raw, t: model.forward(raw, cal.terms, t, cal.b_d) + shift)
    assert loss.worst_mg == pytest.approx(5.0, rel=1e-9)
    assert loss.reference_mg == pytest.approx(5.0, rel=1e-9)


def test_loss_without_temperature_range_is_at_25c():
    cal = make_cal(3, valid=None)
    seen = []

    def correct(raw, t):
        seen.append(t)
        return model.forward(raw, cal.terms, t, cal.b_d)

    loss = compute_loss(cal, correct)
    assert set(seen) == {25.0} and loss.temperatures_c == (25.0, 25.0)
    assert G0 == 9.80665
