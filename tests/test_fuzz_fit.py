"""Fuzzing the fitters: random and near-degenerate designs give a sound fit or a CalibfitError.

Designs are drawn by hypothesis: 1 to 40 static windows whose directions are
random, nearly coplanar, leave one axis barely loaded, or repeat a few poses;
noise from zero (a logger that repeats one count) to far above the signal;
known orientation (rig ``reference``) or unknown; ``B_D`` of 0, mid-scale of
16 bits or of 24 bits. Each goes through :func:`calibfit.fit.tumble.fit_tumble`
(windows built directly) and :func:`calibfit.app.pipeline.fit_recordings`
(recordings with samples, static windows from pose labels), and the thermal
path with 1 to 8 temperature groups and MCMC off.

The oracle is :func:`conftest.result_or_calibfit_error`: a result whose
values, standard deviations, residuals and covariance are finite, with a
symmetric positive semi-definite covariance, or a one-line CalibfitError.
Any other exception fails, and so does a fit that takes longer than
:data:`TIME_LIMIT_S` (a hang, caught by a real-time alarm). Bounded runs:
``CALIBFIT_FUZZ_EXAMPLES`` (default 40) per test, no deadline.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import warnings
from collections.abc import Iterator

import numpy as np
from conftest import result_or_calibfit_error
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from calibfit.app.pipeline import FitOptions, fit_recordings
from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.core.recording import Recording
from calibfit.fit.tumble import TumbleFit, TumbleOptions, fit_tumble
from calibfit.windows.static import StaticWindow, WindowOptions

FUZZ_EXAMPLES = int(os.environ.get("CALIBFIT_FUZZ_EXAMPLES", "40"))
FUZZ = settings(max_examples=FUZZ_EXAMPLES, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
#: A fit of at most 8 × 40 windows that takes longer than this is a hang.
TIME_LIMIT_S = 30.0
G = 9.80665
COUNTS_PER_MS2 = 2048 / G
DESIGNS = ("random", "coplanar", "axis-barely", "duplicated", "faces")
B_DS = (0.0, 32768.0, float(2**23))


class FitHang(Exception):
    """A fit ran past :data:`TIME_LIMIT_S`."""


@contextlib.contextmanager
def time_limit(seconds: float = TIME_LIMIT_S) -> Iterator[None]:
    """Raise :class:`FitHang` in the main thread when the block runs too long."""

    def on_alarm(signum, frame):
        raise FitHang(f"fit ran longer than {seconds} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


# ----------------------------------------------------------------- designs
@st.composite
def unit_terms(draw: st.DrawFn, thermal: bool = False) -> np.ndarray:
    """A plausible unit: 2048 counts/g ± 3 %, S < 0, biases to 50 mg, misalignment to 1°."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    terms = model.identity_terms(scale=-COUNTS_PER_MS2 * (1 + rng.uniform(-0.03, 0.03, 3)),
                                 bias=rng.uniform(-50, 50, 3) * 1e-3 * G * COUNTS_PER_MS2)
    terms[0:6, 0] = np.sin(np.deg2rad(rng.uniform(-1, 1, 6)))
    if thermal:
        terms[6:9, 1] = terms[6:9, 0] * rng.uniform(-300, 300, 3) * 1e-6
        terms[9:12, 1] = rng.uniform(-1, 1, 3) * 1e-3 * G * COUNTS_PER_MS2
        terms[:, 2] = terms[:, 1] * rng.uniform(-0.003, 0.003, 12)
    return terms


@st.composite
def directions(draw: st.DrawFn) -> np.ndarray:
    """(W, 3) unit vectors of one of :data:`DESIGNS`, W in 1 … 40."""
    design = draw(st.sampled_from(DESIGNS))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    if design == "faces":
        u = np.vstack([np.eye(3), -np.eye(3)])
        return u[: draw(st.integers(1, 6))]
    n = draw(st.one_of(st.integers(1, 40), st.integers(12, 40)))  # half of them fittable
    u = rng.normal(size=(n, 3))
    eps = draw(st.sampled_from([0.0, 1e-9, 1e-6, 1e-3, 3e-2]))
    if design == "coplanar":  # every direction within eps of one plane
        normal = rng.normal(size=3)
        normal /= np.linalg.norm(normal)
        u -= np.outer(u @ normal, normal)
        u += eps * rng.normal(size=(n, 1)) * normal
    elif design == "axis-barely":  # one axis never (or barely) loaded
        u[:, draw(st.integers(0, 2))] *= eps
    elif design == "duplicated":  # k distinct poses visited again and again
        k = draw(st.integers(1, 6))
        u = u[rng.integers(0, k, n) % max(1, min(k, n))]
        u = u[np.arange(n) % min(k, n)]
    norms = np.linalg.norm(u, axis=1, keepdims=True)
    u = np.where(norms > 0, u / np.where(norms > 0, norms, 1.0), np.array([0.0, 0.0, 1.0]))
    return u


noise = st.sampled_from([0.0, 1e-6, 1e-2, 0.3, 3.0, 100.0, 3000.0, 1e5])


def _window(i: int, mean: np.ndarray, sd: float, n: int, u: np.ndarray | None, b_d: float,
            temperature_c: float = 25.0) -> StaticWindow:
    sc = np.eye(3) * sd**2
    return StaticWindow(
        recording="fuzz", source="fuzz.h5", start=i * n, stop=(i + 1) * n, label=i, n=n,
        mean=mean, cov_mean=sc / n, sample_cov=sc, inflation=1.0,
        temperature_c=temperature_c, temperature_span_c=0.0, t_start=float(i), t_stop=i + 0.5,
        reference=u, g_local=G, b_d=np.full(3, b_d), scale_sign=-np.ones(3),
    )


# ----------------------------------------------------------------- oracle
def _assert_psd(cov: np.ndarray, what: str) -> None:
    assert np.all(np.isfinite(cov)), f"{what}: non-finite covariance"
    d = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    assert np.all(np.diag(cov) >= 0), f"{what}: negative variance"
    scale = np.outer(d, d)
    assert np.all(np.abs(cov - cov.T) <= 1e-8 * scale), f"{what}: covariance not symmetric"
    keep = d > 0  # gauge-fixed terms have exactly zero rows
    assert np.all(cov[~keep] == 0) and np.all(cov[:, ~keep] == 0)
    corr = cov[np.ix_(keep, keep)] / scale[np.ix_(keep, keep)]  # PSD in correlation units
    ev = np.linalg.eigvalsh(0.5 * (corr + corr.T))
    assert ev.min() >= -1e-6, f"{what}: covariance not PSD (correlation eigenvalue {ev.min()})"


def _finite_json(obj: object, path: str = "fit") -> None:
    """No NaN anywhere in the diagnostics (None for 'not applicable'; inf only for a condition)."""
    if hasattr(obj, "items"):
        for k, v in obj.items():
            _finite_json(v, f"{path}.{k}")
    elif isinstance(obj, list | tuple):
        for i, v in enumerate(obj):
            _finite_json(v, f"{path}[{i}]")
    elif isinstance(obj, float | np.floating):
        assert not math.isnan(obj), f"NaN in the result at {path}"


def _outcome(result: object) -> None:
    """Label the example for ``--hypothesis-show-statistics`` (how many fits, how many refusals)."""
    if isinstance(result, CalibfitError):
        event(f"refused: {result.reason.split(':')[0][:40]}")
    else:
        event("fitted")


def check_tumble(result: object) -> None:
    _outcome(result)
    if isinstance(result, CalibfitError):
        return
    assert isinstance(result, TumbleFit)
    assert result.values.shape == (12,) and np.all(np.isfinite(result.values))
    assert np.all(result.values[6:9] != 0)
    _assert_psd(result.covariance, "tumble")
    assert np.all(np.isfinite(result.std))
    assert np.all(np.isfinite(result.norm_residual_mg))
    if result.reference_residual_mg is not None:
        assert np.all(np.isfinite(result.reference_residual_mg))
    assert np.isfinite(result.chi2) and result.covariance_scale > 0
    _finite_json({k: v for k, v in result.diagnostics().items() if k != "chi2_per_dof"})


def check_calibration(result: object) -> None:
    _outcome(result)
    if isinstance(result, CalibfitError):
        return
    assert isinstance(result, Calibration)
    assert np.all(np.isfinite(result.terms)) and np.all(np.isfinite(result.std))
    assert result.covariance is not None
    _assert_psd(np.asarray(result.covariance), "calibration")
    from calibfit.io.coefficients import calibration_from_dict, calibration_to_dict

    doc = calibration_to_dict(result)  # what would be written: must pass the strict reader
    calibration_from_dict(doc, file="fuzz.json")


def _fit_tumble_quiet(windows, options):
    with warnings.catch_warnings(), time_limit():
        warnings.simplefilter("ignore")
        return fit_tumble(windows, options)


def _fit_recordings_quiet(recs, options):
    with warnings.catch_warnings(), time_limit():
        warnings.simplefilter("ignore")
        return fit_recordings(recs, options)


# ----------------------------------------------------------------- tumble
@FUZZ
@given(unit_terms(), directions(), noise, st.booleans(), st.sampled_from(B_DS),
       st.integers(0, 2**32 - 1))
def test_fit_tumble_on_random_designs(terms, u, sd, known, b_d, seed) -> None:
    rng = np.random.default_rng(seed)
    n = 200
    means = model.inverse(G * u, terms, None, b_d)
    means = means + rng.normal(0.0, sd / np.sqrt(n), means.shape)
    windows = [_window(i, means[i], sd, n, u[i] if known else None, b_d)
               for i in range(len(u))]
    opts = TumbleOptions(orientation="known" if known else "unknown")
    check_tumble(result_or_calibfit_error(_fit_tumble_quiet, windows, opts))


# ----------------------------------------------------------------- pipeline
def _recording(name: str, u: np.ndarray, terms: np.ndarray, sd: float, known: bool,
               b_d: float, rng: np.random.Generator, *, temperature_c: float = 25.0,
               quantize: bool = False, n: int = 40, t0: float = 0.0) -> Recording:
    rate = 100.0
    pose, accel = [], []
    for i, d in enumerate(u):
        pose += [i] * n + [-1] * 5
        accel += [G * d] * n + [[0.3 * G, 0.2 * G, 0.4 * G]] * 5
    pose_a = np.array(pose)
    raw = model.inverse(np.array(accel), terms, temperature_c, b_d)
    raw = raw + rng.normal(0.0, sd, raw.shape) if sd > 0 else raw
    if quantize:
        raw = np.round(raw)
    m = pose_a.size
    return Recording(
        name=name, sensor_id="fuzz", sample_rate_hz=rate, raw_units="counts",
        time=t0 + np.arange(m) / rate, raw=raw, temperature=np.full(m, temperature_c),
        pose=pose_a, reference=u if known else None, b_d=np.full(3, b_d), g_local=G,
        source="fuzz.h5",
    )


_WINDOWS = WindowOptions(trim_s=0.05, min_duration_s=0.1)


@FUZZ
@given(unit_terms(), directions(), noise, st.booleans(), st.sampled_from(B_DS), st.booleans(),
       st.integers(0, 2**32 - 1))
def test_fit_recordings_on_random_designs(terms, u, sd, known, b_d, quantize, seed) -> None:
    rng = np.random.default_rng(seed)
    rec = _recording("tumble", u, terms, sd, known, b_d, rng, quantize=quantize)
    opts = FitOptions(windows=_WINDOWS, mcmc=False, progress=False,
                      tumble=TumbleOptions(orientation="auto"))
    check_calibration(result_or_calibfit_error(_fit_recordings_quiet, [rec], opts))


# ----------------------------------------------------------------- thermal
from calibfit.fit import thermal  # noqa: E402


@FUZZ
@given(unit_terms(thermal=True), st.integers(1, 8), st.data())
def test_thermal_path_on_random_groups(terms, n_groups, data) -> None:
    seed = data.draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    known = data.draw(st.booleans())
    sd = data.draw(st.sampled_from([0.0, 0.3, 3.0, 300.0]))
    temps = np.sort(rng.choice(np.arange(-40, 86, 5), n_groups, replace=False)).astype(float)
    recs = []
    t0 = 0.0
    for k, temp in enumerate(temps):
        u = data.draw(directions())
        rec = _recording(f"g{k}", u, terms, sd, known, 0.0, rng, temperature_c=float(temp),
                         quantize=data.draw(st.booleans()), n=30, t0=t0)
        t0 = float(rec.time[-1]) + 10.0
        recs.append(rec)
    estimate = data.draw(st.sampled_from(["auto", "two-stage", "joint"]))
    order = data.draw(st.sampled_from(["auto", "auto-bic", 1, 3]))
    opts = FitOptions(windows=_WINDOWS, mcmc=False, progress=False,
                      thermal=thermal.ThermalOptions(estimate=estimate, order=order))
    check_calibration(result_or_calibfit_error(_fit_recordings_quiet, recs, opts))
