"""Tumble fit at one temperature: recovery against the Cramér–Rao bound, honest
uncertainty, identifiability checks, outliers and the χ² warning.

Windows are simulated directly here (samples drawn per static window, then
their mean and sample covariance), so these tests do not depend on the
recording simulator; the end-to-end versions on ``data_synth`` recordings are
in ``test_fit_cli.py``.

Tolerances
----------
Every recovery check compares each coefficient's error with its Cramér–Rao
standard deviation ``σ_CRLB`` (the Fisher information of the window-mean
model at the truth, with the true window-mean covariances σ²/n). An efficient
estimator's error is then N(0, σ_CRLB²) to first order. ``|error| ≤ 4.5 σ``
fails for a correct fit with probability 6.8e-6 per coefficient, i.e. at most
12 × 6.8e-6 ≈ 8e-5 per fitted unit (Bonferroni). Seeds are fixed, so the
tests are deterministic; the rate says how unlucky a seed would have to be.
"""

from __future__ import annotations

import dataclasses
import os
import warnings

import numpy as np
import pytest
from scipy import stats

from calibfit.core import model
from calibfit.core.errors import FitQualityWarning, IdentifiabilityError
from calibfit.core.gravity import MG, STANDARD_GRAVITY
from calibfit.core.sensor import ACCELEROMETER, FieldReference, Sensor
from calibfit.fit.design import Design, check_identifiable
from calibfit.fit.fisher import FREE_KNOWN, FREE_UNKNOWN, fisher
from calibfit.fit.outliers import studentized
from calibfit.fit.tumble import TumbleOptions, fit_tumble
from calibfit.fit.window_model import evaluate
from calibfit.windows.static import StaticWindow

G0 = 9.80665
#: Per-sample noise, counts (a VN-100-class part at 200 Hz, 2048 counts/g: ~1.4 mg).
SIGMA = np.array([2.9, 3.1, 3.3])
#: Samples per static window (2 s at 200 Hz).
N_SAMPLES = 400
#: Bonferroni bound of the recovery checks (see the module docstring).
K_SIGMA = 4.5


# ----------------------------------------------------------------- simulation
def dirs26() -> np.ndarray:
    """Faces, edges and corners of a cube: 26 unit vectors."""
    d = [np.array([x, y, z], float) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1)]
    return np.array([v / np.linalg.norm(v) for v in d if np.any(v)])


def faces6() -> np.ndarray:
    """The six faces of a cube."""
    return np.vstack([np.eye(3), -np.eye(3)])


def sphere(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` directions spread over the sphere (hand placement)."""
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1)[:, None]


def draw_unit(rng: np.random.Generator, *, gauge: bool = False) -> np.ndarray:
    """Coefficient values of one unit: ±3 % scale, ≤ 50 mg bias, ≤ 1° misalignment."""
    s_nom = 2048.0 / G0
    values = np.zeros(12)
    values[0:6] = rng.uniform(-1, 1, 6) * np.radians(1.0)
    values[6:9] = -s_nom * (1 + rng.uniform(-0.03, 0.03, 3))
    values[9:12] = rng.uniform(-50, 50, 3) * 1e-3 * G0 * s_nom
    if gauge:
        values[[0, 1, 3]] = 0.0  # M_XY = M_XZ = M_YZ = 0 (sensor-x-xy)
    return values


def true_means(values: np.ndarray, dirs: np.ndarray, g: float = G0, b_d: float = 0.0):
    """Noise-free raw window means of the given specific-force directions."""
    terms = np.zeros((12, 4))
    terms[:, 0] = values
    return model.inverse(g * dirs, terms, None, b_d)


def make_windows(
    values: np.ndarray,
    dirs: np.ndarray,
    rng: np.random.Generator,
    *,
    known: bool,
    sigma: np.ndarray = SIGMA,
    n: int = N_SAMPLES,
    g: float = G0,
    b_d: float = 0.0,
    reference: np.ndarray | None = None,
    offsets: dict[int, np.ndarray] | None = None,
) -> list[StaticWindow]:
    """Simulate one static window per direction: white samples, mean, sample covariance.

    ``reference`` (default ``dirs``) is what the rig claims; ``offsets`` adds a
    raw shift to some windows (a bump during the hold).
    """
    ref = dirs if reference is None else reference
    v = true_means(values, dirs, g, b_d)
    out = []
    for i in range(len(dirs)):
        x = v[i] + rng.normal(size=(n, 3)) * sigma
        if offsets and i in offsets:
            x = x + offsets[i]
        sc = np.cov(x, rowvar=False)
        out.append(
            StaticWindow(
                recording="sim", source="", start=i * n, stop=(i + 1) * n, label=i, n=n,
                mean=x.mean(axis=0), cov_mean=sc / n, sample_cov=sc, inflation=1.0,
                temperature_c=25.0, temperature_span_c=0.0, t_start=0.0, t_stop=n / 200.0,
                reference=ref[i] if known else None, g_local=g, b_d=np.full(3, b_d),
                scale_sign=-np.ones(3),
            )
        )  # fmt: skip
    return out


def crlb_std(
    values: np.ndarray, dirs: np.ndarray, *, known: bool, sigma: np.ndarray = SIGMA,
    n: int = N_SAMPLES, g: float = G0,
) -> np.ndarray:
    """Cramér–Rao standard deviation of each coefficient (0 for gauge-fixed ones)."""
    covs = np.broadcast_to(np.diag(sigma**2 / n), (len(dirs), 3, 3))
    means = true_means(values, dirs, g)
    F = fisher(values, means, covs, g_ref=g * dirs if known else None, b_d=np.zeros(3))
    free = list(FREE_KNOWN if known else FREE_UNKNOWN)
    out = np.zeros(12)
    out[free] = np.sqrt(np.diag(np.linalg.inv(F[np.ix_(free, free)])))
    return out


def fit_quietly(windows, options=None):
    with warnings.catch_warnings():
        warnings.simplefilter("error", FitQualityWarning)  # a clean design must not warn
        return fit_tumble(windows, options)


# ----------------------------------------------------------------- recovery
@pytest.mark.parametrize(
    ("design", "known", "seed"),
    [("rig26", True, 1), ("rig6", True, 2), ("rig26", False, 3), ("hand18", False, 4),
     ("hand30", False, 5)],
)  # fmt: skip
def test_recovery_within_crlb(design: str, known: bool, seed: int) -> None:
    rng = np.random.default_rng(seed)
    dirs = {"rig26": dirs26(), "rig6": faces6()}.get(design)
    if dirs is None:
        dirs = sphere(int(design[4:]), rng)
    truth = draw_unit(rng, gauge=not known)
    fit = fit_quietly(make_windows(truth, dirs, rng, known=known))
    crlb = crlb_std(truth, dirs, known=known)
    assert fit.frame == ("reference" if known else "sensor-x-xy")
    assert fit.converged
    free = list(FREE_KNOWN if known else FREE_UNKNOWN)
    z = (fit.values - truth)[free] / crlb[free]
    assert np.all(np.abs(z) < K_SIGMA), dict(zip(np.array(model.COEFF_NAMES)[free], z, strict=True))
    if not known:
        assert np.all(fit.values[[0, 1, 3]] == 0.0)
        assert np.all(fit.covariance[[0, 1, 3], :] == 0.0)
        assert np.all(np.sign(fit.values[6:9]) == -1.0)  # scale_sign


def test_scale_sign_follows_the_recording() -> None:
    """Norms cannot tell an axis from its mirror image: the sign comes from scale_sign."""
    rng = np.random.default_rng(11)
    truth = draw_unit(rng, gauge=True)
    truth[7] = -truth[7]  # y axis falls with specific force: S_Y > 0
    dirs = sphere(20, rng)
    ws = make_windows(truth, dirs, rng, known=False)
    ws = [StaticWindow(**{**w.__dict__, "scale_sign": np.array([-1.0, 1.0, -1.0])}) for w in ws]
    fit = fit_quietly(ws)
    crlb = crlb_std(truth, dirs, known=False)
    free = list(FREE_UNKNOWN)
    assert np.sign(fit.values[7]) == 1.0
    assert np.all(np.abs((fit.values - truth)[free]) < K_SIGMA * crlb[free])


@pytest.mark.parametrize(("design", "known"), [("rig26", True), ("rig6", True), ("hand18", False)])
def test_laplace_std_matches_crlb(design: str, known: bool) -> None:
    """The reported std is the CRLB up to the noise of the estimated window covariances.

    The fit weights each window by its sample covariance Ŝ, not the true Σ.
    With λ_min, λ_max the extreme eigenvalues of Σ^(−1/2)·Ŝ·Σ^(−1/2) over all
    windows, the Fisher information from Ŝ lies between F/λ_max and F/λ_min
    (Loewner order), so each reported std lies within [√λ_min, √λ_max] times
    the CRLB; the Jacobian evaluated at the estimate instead of the truth adds
    a relative change of order σ/(S·g·√n) ≈ 1e-5, covered by a 1e-3 slack.
    """
    rng = np.random.default_rng({"rig26": 21, "rig6": 22, "hand18": 23}[design])
    dirs = {"rig26": dirs26(), "rig6": faces6()}.get(design)
    if dirs is None:
        dirs = sphere(18, rng)
    truth = draw_unit(rng, gauge=not known)
    ws = make_windows(truth, dirs, rng, known=known)
    fit = fit_quietly(ws)
    assert fit.covariance_scale == 1.0
    crlb = crlb_std(truth, dirs, known=known)
    whiten = np.diag(1.0 / SIGMA)
    lam = np.concatenate([np.linalg.eigvalsh(whiten @ w.sample_cov @ whiten) for w in ws])
    free = list(FREE_KNOWN if known else FREE_UNKNOWN)
    ratio = fit.std[free] / crlb[free]
    assert np.all(ratio >= np.sqrt(lam.min()) * (1 - 1e-3)), ratio
    assert np.all(ratio <= np.sqrt(lam.max()) * (1 + 1e-3)), ratio
    # and the bracket itself is narrow: the check has teeth
    assert np.sqrt(lam.max()) - np.sqrt(lam.min()) < 0.3


def test_gls_weights_by_window_covariance() -> None:
    """Windows of unequal noise: the weighted fit reaches the CRLB of that design."""
    rng = np.random.default_rng(31)
    truth = draw_unit(rng)
    dirs = dirs26()
    ws = []
    for i in range(len(dirs)):  # every other window 5× noisier
        sig = SIGMA * (5.0 if i % 2 else 1.0)
        ws += make_windows(truth, dirs[i : i + 1], rng, known=True, sigma=sig)
    fit = fit_quietly(ws)
    covs = np.array([w.cov_mean for w in ws])
    F = fisher(truth, None, covs, g_ref=G0 * dirs)
    crlb = np.sqrt(np.diag(np.linalg.inv(F)))
    assert np.all(np.abs(fit.values - truth) < K_SIGMA * crlb)
    # an unweighted fit would have a std far above this bound on the quiet windows' terms
    assert np.allclose(fit.std, crlb, rtol=0.2)


# ----------------------------------------------------------------- coverage
def _coverage_units() -> int:
    return 400 if os.environ.get("CALIBFIT_FULL") == "1" else 40


def _coverage(known: bool, n_units: int, seed: int):
    rng = np.random.default_rng(seed)
    dirs = dirs26() if known else sphere(24, np.random.default_rng(seed + 1))
    free = list(FREE_KNOWN if known else FREE_UNKNOWN)
    zs, d2 = [], []
    for _ in range(n_units):
        truth = draw_unit(rng, gauge=not known)
        fit = fit_tumble(make_windows(truth, dirs, rng, known=known))
        err = (fit.values - truth)[free]
        cov = fit.covariance[np.ix_(free, free)]
        zs.append(err / np.sqrt(np.diag(cov)))
        d2.append(err @ np.linalg.solve(cov, err))
    return np.array(zs), np.array(d2), len(free)


def _binomial_bounds(n: int, p: float, alpha: float) -> tuple[int, int]:
    """Counts outside which a Binomial(n, p) falls with probability ≤ alpha (two-sided)."""
    return int(stats.binom.ppf(alpha / 2, n, p)), int(stats.binom.isf(alpha / 2, n, p))


def _check_coverage(zs: np.ndarray, d2: np.ndarray, k: int) -> None:
    n_units = len(d2)
    alpha = 1e-3  # false-alarm rate of each binomial check
    # joint: the Mahalanobis distance of each unit's error is χ²(k); units are independent
    inside = int(np.sum(d2 <= stats.chi2.ppf(0.95, k)))
    lo, hi = _binomial_bounds(n_units, 0.95, alpha)
    assert lo <= inside <= hi, (inside, n_units, (lo, hi))
    # marginal 95 % intervals, pooled over coefficients: the count of covered terms has the
    # binomial variance only if coefficients were independent; bound it with the design
    # effect of the fits' own correlation (simulated from the average correlation matrix)
    covered = int(np.sum(np.abs(zs) <= stats.norm.ppf(0.975)))
    corr = np.corrcoef(zs, rowvar=False)
    sim = np.random.default_rng(0).multivariate_normal(np.zeros(k), corr, 20000)
    per_unit = np.sum(np.abs(sim) <= stats.norm.ppf(0.975), axis=1)
    deff = per_unit.var() / (k * 0.95 * 0.05)
    n_eff = max(int(n_units * k / max(deff, 1.0)), 1)
    lo, hi = _binomial_bounds(n_eff, 0.95, alpha)
    rate = covered / (n_units * k)
    assert lo / n_eff <= rate <= hi / n_eff, (rate, n_eff, (lo / n_eff, hi / n_eff))


def test_coverage_rig26() -> None:
    """The reported 95 % intervals cover the truth about 95 % of the time (rig, 26 poses)."""
    _check_coverage(*_coverage(True, _coverage_units(), 101))


@pytest.mark.slow
def test_coverage_hand_unknown_orientation() -> None:
    """The same for unknown orientation (24 hand poses, ML on the gravity norm)."""
    _check_coverage(*_coverage(False, _coverage_units(), 202))


# ----------------------------------------------------------------- refusals
def _plane(n: int, normal: np.ndarray) -> np.ndarray:
    normal = normal / np.linalg.norm(normal)
    a = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b


@pytest.mark.parametrize("known", [True, False])
def test_refuses_poses_in_one_plane(known: bool) -> None:
    rng = np.random.default_rng(41)
    truth = draw_unit(rng, gauge=not known)
    ws = make_windows(truth, _plane(16, np.array([1.0, 1.0, 0.3])), rng, known=known)
    with pytest.raises(IdentifiabilityError, match="degenerate design") as info:
        fit_tumble(ws)
    named = [n for n in model.COEFF_NAMES if n in str(info.value)]
    assert named, str(info.value)


@pytest.mark.parametrize("known", [True, False])
def test_refuses_axis_never_loaded(known: bool) -> None:
    """The z axis stays horizontal in every pose: its scale (and more) is open."""
    rng = np.random.default_rng(42)
    truth = draw_unit(rng, gauge=not known)
    truth[[4, 5]] = 0.0  # z row of M untouched, so the sensitive z axis is platform z
    ws = make_windows(truth, _plane(16, np.array([0.0, 0.0, 1.0])), rng, known=known)
    with pytest.raises(IdentifiabilityError, match="degenerate design") as info:
        fit_tumble(ws)
    msg = str(info.value)
    assert "S_Z" in msg
    if known:  # the third column of K = M·diag(1/S) is never excited
        assert "M_XZ" in msg and "M_YZ" in msg
    assert not msg.startswith(":")  # no empty location for an in-memory recording


@pytest.mark.parametrize(("known", "n"), [(True, 3), (False, 8)])
def test_refuses_too_few_poses(known: bool, n: int) -> None:
    rng = np.random.default_rng(43)
    truth = draw_unit(rng, gauge=not known)
    dirs = faces6()[:n] if known else sphere(n, rng)
    with pytest.raises(IdentifiabilityError, match="too few poses"):
        fit_tumble(make_windows(truth, dirs, rng, known=known))


def test_four_known_poses_are_the_minimum_and_fit() -> None:
    """Four known, non-coplanar poses: 12 equations for 12 coefficients, no drift.

    The fit is exactly determined: no degree of freedom for a χ² test, but the
    covariance of the GLS solution is still the inverse Fisher information of
    the (estimated) window covariances, so each std lies in the same bracket
    around the CRLB as for larger designs (see test_laplace_std_matches_crlb).
    With a bias drift the same four poses cannot be fitted, and the message
    says so.
    """
    rng = np.random.default_rng(45)
    dirs = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]) / np.sqrt(3.0)
    truth = draw_unit(rng)
    ws = make_windows(truth, dirs, rng, known=True)
    fit = fit_tumble(ws)
    assert fit.dof == 0 and len(fit.windows) == 4 and fit.frame == "reference"
    assert np.isnan(fit.chi2_per_dof)
    crlb = crlb_std(truth, dirs, known=True)
    whiten = np.diag(1.0 / SIGMA)
    lam = np.concatenate([np.linalg.eigvalsh(whiten @ w.sample_cov @ whiten) for w in ws])
    free = list(FREE_KNOWN)
    ratio = fit.std[free] / crlb[free]
    assert np.all(ratio >= np.sqrt(lam.min()) * (1 - 1e-3)), ratio
    assert np.all(ratio <= np.sqrt(lam.max()) * (1 + 1e-3)), ratio
    timed = [dataclasses.replace(w, t_start=10.0 * i, t_stop=10.0 * i + 2.0)
             for i, w in enumerate(ws)]  # holds one after another: drift terms exist
    with pytest.raises(IdentifiabilityError, match="too few poses for the linear bias drift"):
        fit_tumble(timed, TumbleOptions(bias_drift="linear"))


def test_known_orientation_asked_without_reference() -> None:
    rng = np.random.default_rng(44)
    ws = make_windows(draw_unit(rng), dirs26(), rng, known=False)
    with pytest.raises(IdentifiabilityError, match="reference"):
        fit_tumble(ws, TumbleOptions(orientation="known"))


def test_unknown_orientation_can_be_forced_on_a_rig() -> None:
    rng = np.random.default_rng(45)
    truth = draw_unit(rng, gauge=True)
    fit = fit_quietly(make_windows(truth, dirs26(), rng, known=True),
                      TumbleOptions(orientation="unknown"))  # fmt: skip
    assert fit.frame == "sensor-x-xy"
    crlb = crlb_std(truth, dirs26(), known=False)
    free = list(FREE_UNKNOWN)
    assert np.all(np.abs((fit.values - truth)[free]) < K_SIGMA * crlb[free])


# ----------------------------------------------------------------- outliers and χ²
@pytest.mark.parametrize("known", [True, False])
def test_bumped_hold_is_dropped(known: bool) -> None:
    """A hold bumped into another attitude (a 3° shift of its mean) is dropped with a warning."""
    rng = np.random.default_rng(51)
    truth = draw_unit(rng, gauge=not known)
    dirs = dirs26()
    bump = 3 * np.radians(3.0) * G0 * np.abs(truth[6:9])  # ≈ 3° of specific force, counts
    ws = make_windows(truth, dirs, rng, known=known, offsets={7: bump * np.array([1, -1, 0.5])})
    with pytest.warns(FitQualityWarning, match="dropped as an outlier"):
        fit = fit_tumble(ws)
    assert [w.label for w in fit.dropped] == [7]
    assert len(fit.windows) == len(dirs) - 1
    assert fit.covariance_scale == 1.0  # the rest fits the noise
    free = list(FREE_KNOWN if known else FREE_UNKNOWN)
    crlb = crlb_std(truth, np.delete(dirs, 7, axis=0), known=known)
    assert np.all(np.abs((fit.values - truth)[free]) < K_SIGMA * crlb[free])
    assert "dropped" in fit.warnings[0]
    assert fit.diagnostics()["windows_dropped"] == [ws[7].key]


def test_outlier_kept_when_asked() -> None:
    rng = np.random.default_rng(52)
    truth = draw_unit(rng)
    bump = np.array([300.0, -300.0, 150.0])
    ws = make_windows(truth, dirs26(), rng, known=True, offsets={3: bump})
    with pytest.warns(FitQualityWarning, match="far above the noise"):
        fit = fit_tumble(ws, TumbleOptions(drop_outliers=False))
    assert fit.dropped == ()
    # the default extra scatter carries the misfit, not a χ²/dof scale (Student-t factor only)
    assert fit.extra_scatter["on"]
    assert fit.covariance_scale == pytest.approx(fit.extra_scatter["t_factor"])
    with pytest.warns(FitQualityWarning, match="far above the noise"):
        off = fit_tumble(ws, TumbleOptions(drop_outliers=False, extra_scatter="off"))
    assert off.covariance_scale > 1.0 and not off.extra_scatter["on"]


def test_tilted_faces_trusted_as_exact_warn() -> None:
    """Six hand-placed faces (2° placement error) trusted as exact: residuals far above noise.

    The χ² test fails, the covariance is inflated by χ²/dof, and the error of
    the misalignment terms is of the placement error's size, far beyond the
    noise-only CRLB: exactly what the warning is for.
    """
    rng = np.random.default_rng(61)
    truth = draw_unit(rng)
    nominal = faces6()
    tilted = []
    for r in nominal:
        axis = np.cross(r, rng.normal(size=3))
        axis /= np.linalg.norm(axis)
        ang = np.radians(2.0)
        tilted.append(r * np.cos(ang) + np.cross(axis, r) * np.sin(ang))
    ws = make_windows(truth, np.array(tilted), rng, known=True, reference=nominal)
    with pytest.warns(FitQualityWarning, match="far above the noise") as rec:
        fit = fit_tumble(ws)
    assert any("trusted as exact" in str(w.message) for w in rec)
    assert fit.chi2_per_dof > 100
    sc = fit.extra_scatter
    assert sc["on"] and max(sc["tau_mg"], sc["tilt_mg"]) > 1.0
    assert fit.covariance_scale == pytest.approx(sc["t_factor"]) and sc["t_factor"] > 1
    assert fit.dropped == ()  # no single face is to blame; nothing dropped
    with pytest.warns(FitQualityWarning, match="far above the noise"):
        off = fit_tumble(ws, TumbleOptions(extra_scatter="off"))
    assert off.covariance_scale == pytest.approx(off.chi2_per_dof)


def test_poorly_conditioned_design_warns_and_names_coefficients() -> None:
    """Ten hand poses bunched around +z and the x axis (like a hand session with few poses)."""
    import warnings as _w

    from calibfit.core.errors import FitQualityWarning

    rng = np.random.default_rng(7)
    base = np.array([[0, 0, -1.0], [1, 0, 0], [-1, 0, 0], [0, 0, 1.0]])
    dirs = np.vstack([base, base[:2] + rng.normal(0, 0.05, (2, 3)),
                      [[0.15, 1, 0.1], [0.1, 0.9, -0.2]], base[2:] + rng.normal(0, 0.05, (2, 3))])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    truth = np.array([0, 0, 0.002, 0, -0.001, 0.003, -209.0, -208.0, -210.0, 20.0, -30.0, 10.0])
    terms = np.zeros((12, 4))
    terms[:, 0] = truth
    n, sig = 2000, 8.0
    windows = []
    for i, r in enumerate(dirs):
        v = model.inverse(9.80665 * r, terms) + rng.normal(0, sig / np.sqrt(n), 3)
        c = np.eye(3) * sig**2 / n
        windows.append(StaticWindow("hand", "", 0, n, i, n, v, c, c * n, 1.0, 25.0, 0.0, 0.0,
                                    1.0, None, 9.80665, np.zeros(3), -np.ones(3)))
    with _w.catch_warnings(record=True) as caught:
        _w.simplefilter("always")
        fit = fit_tumble(windows)
    assert fit.condition > 100
    msgs = [str(c.message) for c in caught if issubclass(c.category, FitQualityWarning)]
    weak = [m for m in msgs if "poorly conditioned" in m]
    assert len(weak) == 1, msgs
    # y is loaded only by two poses near +y: its scale, bias and the y-misalignment
    # are the weak combination, and the message must say so
    named = weak[0].split("the combination of ")[1].split(" is determined")[0].split(", ")
    assert len(named) > 1
    assert named and set(named) <= {"M_YX", "M_ZY", "S_Y", "B_Y", "M_ZX", "S_Z", "B_Z"}, named
    assert weak[0] in fit.warnings


def test_window_with_a_stuck_axis_is_refused_with_a_clear_message() -> None:
    """Zero variance cannot be weighted: refuse, naming the axis, not a LinAlgError."""
    windows = []
    for i, r in enumerate(np.eye(3).tolist() + (-np.eye(3)).tolist()):
        c = np.eye(3) * 0.01
        if i == 2:
            c[1, 1] = 0.0  # raw_y constant over the whole window
        windows.append(StaticWindow("r", "f.h5", 10 * i, 10 * i + 9, i, 500,
                                    -209.0 * 9.8 * np.array(r), c, c * 500, 1.0, 25.0, 0.0,
                                    0.0, 1.0, np.array(r), 9.80665, np.zeros(3), -np.ones(3)))
    with pytest.raises(IdentifiabilityError, match=r"raw_y did not change at all") as err:
        fit_tumble(windows)
    assert "f.h5" in str(err.value) and "recording 'r'" in str(err.value)


# ----------------------------------------------------------------- studentized outlier test
def _n_units(small: int, full: int) -> int:
    return full if os.environ.get("CALIBFIT_FULL") == "1" else small


def test_studentized_deleted_residual_false_drop_rate_on_clean_data() -> None:
    """Clean units: the studentized statistic is χ², so the Bonferroni test errs at ≤ α.

    Twelve hand poses put leverage ≈ 0.99 on some window; dividing its deleted
    residual by the window's own variance only (the old statistic) would flag
    it in most units. Here the ungated test at a deliberately large α = 0.05
    must exceed its χ² limit in at most α of the units (Bonferroni over the
    windows makes the rate ≤ α); the count of units is binomial, checked at
    a 10⁻³ false-failure rate. The fit itself (gated by the global χ² test,
    α = 10⁻³) must drop nothing beyond its binomial bound either.
    """
    rng = np.random.default_rng(808)
    alpha, n_units = 0.05, _n_units(60, 400)
    flagged = drops = 0
    for k in range(n_units):
        known = k % 2 == 0
        dirs = dirs26() if known else sphere(12, rng)
        truth = draw_unit(rng, gauge=not known)
        ws = make_windows(truth, dirs, rng, known=known)
        fit = fit_tumble(ws)
        drops += len(fit.dropped) > 0
        dvec = np.zeros(0)
        t, rank = studentized(Design.of(fit.windows, known, "none"), fit.values, dvec)
        lim = stats.chi2.isf(alpha / len(ws), np.maximum(rank, 1))
        flagged += bool(np.any((rank > 0) & (t > lim)))
    assert flagged <= stats.binom.isf(1e-3, n_units, alpha), flagged
    assert drops <= stats.binom.isf(1e-3, n_units, TumbleOptions().outlier_alpha), drops


def _tilted(dirs: np.ndarray, rng: np.random.Generator, deg: float) -> np.ndarray:
    out = []
    for r in dirs:
        axis = np.cross(r, rng.normal(size=3))
        axis /= np.linalg.norm(axis)
        ang = np.radians(deg) * rng.rayleigh() / np.sqrt(np.pi / 2)
        out.append(r * np.cos(ang) + np.cross(axis, r) * np.sin(ang))
    return np.array(out)


@pytest.mark.parametrize("case", ["tilted-rig", "drifting-hand"])
def test_global_misfit_drops_nothing_but_warns(case: str) -> None:
    """A misfit shared by every window (rig errors, bias walk) is not one window's fault.

    The test of the worst window is an F test against the others' own χ²/dof,
    so a scatter common to all windows is not blamed on the largest one; the
    χ² warning fires and the covariance is scaled instead.
    """
    rng = np.random.default_rng({"tilted-rig": 71, "drifting-hand": 72}[case])
    n_units = _n_units(6, 40)
    dropped = warned = 0
    for _ in range(n_units):
        if case == "tilted-rig":  # every rig pose off by ≈ 0.1° RMS against its reference
            truth = draw_unit(rng)
            ws = make_windows(truth, _tilted(dirs26(), rng, 0.1), rng, known=True,
                              reference=dirs26())  # fmt: skip
        else:  # a bias random walk between 18 hand poses, 4 windows' noise per step
            truth = draw_unit(rng, gauge=True)
            walk = np.cumsum(rng.normal(size=(18, 3)) * 4 * SIGMA / np.sqrt(N_SAMPLES), axis=0)
            ws = make_windows(truth, sphere(18, rng), rng, known=False,
                              offsets=dict(enumerate(walk)))  # fmt: skip
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always")
            fit = fit_tumble(ws)
        dropped += len(fit.dropped)
        warned += any("far above the noise" in str(w.message) for w in rec)
    assert dropped == 0
    assert warned == n_units


def test_six_face_rig_bumped_face_is_detected_but_not_attributed() -> None:
    """Six faces, 12 unknowns, dof 6: a bump is seen, but not which face carries it.

    Each face has leverage ≈ 2/3 in every direction (the eigenvalues of
    I − H_w are ≈ 1/3, summing to 3·6 − 12 = 6 over the faces), and the five
    others still determine all 12 coefficients (dof 3) — but deleting the
    bumped face or another one fits the rest equally well (the ±x faces alone
    share S_X and B_X), so no window is dropped: the χ² warning fires, the
    covariance is scaled, and a warning says the design cannot tell which.
    """
    rng = np.random.default_rng(91)
    truth = draw_unit(rng)
    ws = make_windows(truth, faces6(), rng, known=True)
    fit0 = fit_quietly(ws)
    _, J, _ = evaluate(Design.of(ws, True, "none"), fit0.values, np.zeros(0))
    Jf = J.reshape(-1, 12)
    H = Jf @ np.linalg.solve(Jf.T @ Jf, Jf.T)
    lev = np.array([np.linalg.eigvalsh(np.eye(3) - H[3 * w : 3 * w + 3, 3 * w : 3 * w + 3])
                    for w in range(6)])  # fmt: skip
    assert lev.sum() == pytest.approx(6.0)
    assert np.all((lev > 0.2) & (lev < 0.5)), lev
    check_identifiable(ws[1:], True)  # five faces still determine every coefficient
    for comp in ([1.0, 0.0, 0.0], [0.0, 1.0, 1.0]):  # along the face's own axis, and across
        bump = np.radians(3.0) * G0 * np.abs(truth[6:9]) * np.array(comp)
        ws = make_windows(truth, faces6(), rng, known=True, offsets={0: bump})
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always")
            fit = fit_tumble(ws)
        msgs = [str(w.message) for w in rec]
        assert fit.dropped == ()
        assert any("cannot tell which" in m for m in msgs), msgs
        assert any("far above the noise" in m for m in msgs), msgs
        sc = fit.extra_scatter
        assert sc["on"] and max(sc["tau_mg"], sc["tilt_mg"]) > 0


def test_bumped_hold_dropped_with_fewer_than_ten_windows() -> None:
    """Nine rig poses: one drop is allowed when the other eight still determine everything."""
    rng = np.random.default_rng(92)
    truth = draw_unit(rng)
    d = dirs26()
    dirs = np.vstack([faces6(), d[[0, 8, 20]]])  # six faces and three corners
    bump = np.radians(3.0) * G0 * np.abs(truth[6:9]) * np.array([1.0, -1.0, 0.5])
    ws = make_windows(truth, dirs, rng, known=True, offsets={7: bump})
    with pytest.warns(FitQualityWarning, match="dropped as an outlier"):
        fit = fit_tumble(ws)
    assert [w.label for w in fit.dropped] == [7]
    assert fit.covariance_scale == 1.0
    crlb = crlb_std(truth, np.delete(dirs, 7, axis=0), known=True)
    assert np.all(np.abs(fit.values - truth) < K_SIGMA * crlb)


# ----------------------------------------------------------------- bias drift
def _drifting_windows(truth, dirs, rng, rate, hold_s=4.0):
    """Windows of consecutive holds whose bias drifts at ``rate`` (raw/s) from t = 0."""
    ws = make_windows(truth, dirs, rng, known=True)
    out = []
    for i, w in enumerate(ws):
        t0, t1 = i * hold_s, i * hold_s + w.n / 200.0
        out.append(StaticWindow(**{**w.__dict__, "t_start": t0, "t_stop": t1,
                                   "mean": w.mean + rate * 0.5 * (t0 + t1)}))  # fmt: skip
    return out


def test_linear_bias_drift_restores_coverage() -> None:
    """A bias drifting by 0.01 mg/s during a 26-pose tumble (0.26 mg over it).

    Without the drift terms the window means move between windows and the
    reported covariance is far too small (coverage collapses: measured < 0.2);
    with ``bias_drift='linear'`` the coefficients (B at the first window's
    start) cover the truth at the nominal 95 % and the fitted drift is within
    the Bonferroni bound of its std.
    """
    n_units = _coverage_units()
    rng = np.random.default_rng(303)
    dirs = dirs26()
    zs, d2, d2_none, zd = [], [], [], []
    for _ in range(n_units):
        truth = draw_unit(rng)
        rate = rng.normal(size=3) * 0.01 * 1e-3 * G0 * np.abs(truth[6:9])  # 0.01 mg/s, raw/s
        ws = _drifting_windows(truth, dirs, rng, rate)
        fit = fit_tumble(ws, TumbleOptions(bias_drift="linear", drop_outliers=False))
        err = fit.values - truth
        zs.append(err / fit.std)
        d2.append(err @ np.linalg.solve(fit.covariance, err))
        zd.append((fit.drift[0] - rate) / fit.drift_std[0])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FitQualityWarning)
            f0 = fit_tumble(ws, TumbleOptions(drop_outliers=False))
        e0 = f0.values - truth
        d2_none.append(e0 @ np.linalg.solve(f0.covariance, e0))
    _check_coverage(np.array(zs), np.array(d2), 12)
    assert np.all(np.abs(zd) < K_SIGMA)
    lo, _ = _binomial_bounds(n_units, 0.95, 1e-3)
    assert np.sum(np.array(d2_none) <= stats.chi2.ppf(0.95, 12)) < lo
    diag = fit.diagnostics()["bias_drift"]
    assert diag["model"] == "linear" and set(diag["recordings"]) == {"sim"}
    assert len(diag["recordings"]["sim"]["mg_per_s_std"]) == 3


def test_bias_drift_needs_enough_poses() -> None:
    rng = np.random.default_rng(304)
    truth = draw_unit(rng, gauge=True)
    dirs = sphere(11, rng)
    ws = make_windows(truth, dirs, rng, known=False)
    ws = [StaticWindow(**{**w.__dict__, "t_start": 4.0 * i, "t_stop": 4.0 * i + 2})
          for i, w in enumerate(ws)]  # fmt: skip
    with pytest.raises(IdentifiabilityError, match="bias drift"):
        fit_tumble(ws, TumbleOptions(bias_drift="linear"))



# ----------------------------------------------------------------- sensor
#: An accelerometer that reports its residuals in µg: the same field, another residual unit.
_MICRO_G = Sensor("accelerometer", FieldReference(name="gravity", units="m/s^2",
                                                  nominal=STANDARD_GRAVITY, residual_unit="ug",
                                                  residual_scale=MG * 1e-3))  # fmt: skip


def test_the_sensor_is_a_parameter_of_the_fit() -> None:
    """The reference field enters as a Sensor: the accelerometer by default, and its
    residual unit is the one the residuals and the drift are reported in.

    With known orientation the GLS solution does not depend on the field's
    units at all, so the coefficients are equal bit for bit and the covariance
    to rounding (the drift terms are scaled by the unit before the inversion);
    the residuals scale by exactly 1000 (mg → µg), and the drift rates are
    reported per µg under keys named after the unit.
    """
    rng = np.random.default_rng(306)
    truth = draw_unit(rng)
    rate = rng.normal(size=3) * 0.01 * 1e-3 * G0 * np.abs(truth[6:9])
    ws = _drifting_windows(truth, dirs26(), rng, rate)
    opts = TumbleOptions(bias_drift="linear", drop_outliers=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FitQualityWarning)
        acc = fit_tumble(ws, opts)
        micro = fit_tumble(ws, opts, sensor=_MICRO_G)
    assert acc.sensor is ACCELEROMETER and micro.sensor is _MICRO_G
    np.testing.assert_array_equal(micro.values, acc.values)
    np.testing.assert_allclose(micro.covariance, acc.covariance, rtol=1e-9, atol=0)
    np.testing.assert_allclose(micro.norm_residual_mg, 1e3 * acc.norm_residual_mg, rtol=1e-12)
    np.testing.assert_allclose(micro.reference_residual_mg, 1e3 * acc.reference_residual_mg,
                               rtol=1e-12)
    d_acc = acc.diagnostics()["bias_drift"]["recordings"]["sim"]
    d_micro = micro.diagnostics()["bias_drift"]["recordings"]["sim"]
    assert set(d_micro) == {"raw_per_s", "raw_per_s_std", "ug_per_s", "ug_per_s_std"}
    np.testing.assert_allclose(d_micro["ug_per_s"], 1e3 * np.array(d_acc["mg_per_s"]),
                               rtol=1e-12)


# ----------------------------------------------------------------- convergence
def test_converged_reflects_the_whole_reweighting(monkeypatch) -> None:
    """A solver whose every pass 'succeeds' but never settles is not converged."""
    import scipy.optimize

    real = scipy.optimize.least_squares
    calls = {"n": 0}

    def restless(*args, **kwargs):
        res = real(*args, **kwargs)
        calls["n"] += 1
        res.x = res.x * (1 + 1e-6 * (-1) ** calls["n"])  # success, but the estimate moves
        return res

    monkeypatch.setattr(scipy.optimize, "least_squares", restless)
    rng = np.random.default_rng(305)
    truth = draw_unit(rng, gauge=True)
    ws = make_windows(truth, sphere(18, rng), rng, known=False)
    with pytest.warns(FitQualityWarning, match="did not converge"):
        fit = fit_tumble(ws, TumbleOptions(drop_outliers=False))
    assert not fit.converged
