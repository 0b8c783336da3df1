"""The extra scatter on the real sessions of ``../shared/real_data`` (skipped when absent).

Leave-one-window-out: each static window in turn is held out, the rest
fitted by calibfit's defaults and by an unweighted fit of the same windows
(every window covariance the identity), and the held-out window's residual
under each is compared (reference residual with known orientation, norm
residual without).

- imucal_annotated as exact faces: hand-placed faces trusted as exact, χ²/dof
  ≈ 3.7·10³. The scatter is on in every fold (an orientation scatter τ_t of
  1–10 mg, an isotropic τ of 0–3 mg); calibfit predicts the held-out face
  better than the unweighted fit (16.4 against 18.5 mg RMS: a left-out face
  leaves its axis poorly determined, hence the size).
- mpu6050_tomisuarez2: eleven hand poses, unknown orientation, χ²/dof 0.39:
  the χ² test passes, the scatter stays off (auto) and nothing changes. With
  ten windows per fold (one degree of freedom) no test can see model error;
  with 4 of the 11 windows on the recording's pooled noise covariance
  (``fit.noise_pooling``) calibfit predicts the held-out pose better than
  the unweighted fit (1.15 against 1.23 mg RMS; 1.30 with every window on
  its own covariance), and validate's expectation of it is conservative
  (observed over expected 0.65). The χ²/dof of 8.6 quoted in issue 14 for
  "one of them" is not this session as calibfit finds it.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest

from calibfit.app.pipeline import collect_windows
from calibfit.core import model
from calibfit.core.errors import CalibfitWarning
from calibfit.core.gravity import MG
from calibfit.core.options import TumbleOptions
from calibfit.fit.tumble import fit_tumble
from calibfit.io.readers import read_recordings

pytestmark = pytest.mark.real_data


def _unweighted(ws):
    c = float(np.median([np.trace(w.cov_mean) / 3 for w in ws]))
    return [dataclasses.replace(w, cov_mean=np.eye(3) * c) for w in ws]


def _residual_mg(values: np.ndarray, w, known: bool) -> float:
    terms = np.zeros((12, 4))
    terms[:, 0] = values
    a = model.forward(w.mean, terms, None, w.b_d)
    r = np.linalg.norm(a - w.g_local * w.reference) if known else np.linalg.norm(a) - w.g_local
    return float(r) / MG


def _leave_one_out(path: Path, known: bool):
    ws = list(collect_windows(read_recordings([path])))
    orientation = "known" if known else "unknown"
    ours, theirs, scatter = [], [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibfitWarning)
        for i in range(len(ws)):
            rest = ws[:i] + ws[i + 1:]
            f = fit_tumble(rest, TumbleOptions(orientation=orientation))
            g = fit_tumble(_unweighted(rest), TumbleOptions(
                orientation=orientation, extra_scatter="off", drop_outliers=False))
            ours.append(_residual_mg(f.values, ws[i], known))
            theirs.append(_residual_mg(g.values, ws[i], known))
            scatter.append(f.extra_scatter)
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))  # noqa: E731
    return rms(ours), rms(theirs), scatter


def test_imucal_trusted_faces_get_a_scatter_and_predict_better(real_data_dir: Path,
                                                               tmp_path: Path) -> None:
    src = real_data_dir / "imucal_annotated" / "annotated_session.csv"
    inp = tmp_path / "annotated_session.csv"
    inp.write_text("# reference: faces\n" + src.read_text())
    ours, theirs, scatter = _leave_one_out(inp, known=True)
    assert all(s["on"] and "rejects" in s["reason"] for s in scatter)
    assert max(s["tilt_mg"] for s in scatter) > 1.0  # faces off by a fraction of a degree
    assert ours <= theirs, (ours, theirs)
    print(f"imucal faces, leave one out: calibfit {ours:.2f} mg, unweighted {theirs:.2f} mg; "
          f"τ_t {[round(s['tilt_mg'], 2) for s in scatter]} mg, "
          f"τ {[round(s['tau_mg'], 2) for s in scatter]} mg")


def test_mpu6050_scatter_stays_off(real_data_dir: Path) -> None:
    src = real_data_dir / "mpu6050_tomisuarez2" / "calibration_session.csv"
    ours, theirs, scatter = _leave_one_out(src, known=False)
    assert not any(s["on"] for s in scatter)
    assert all("passes" in s["reason"] for s in scatter)
    # one degree of freedom per fold: noise weights against equal weights, within 15 %
    assert ours < 1.15 * theirs, (ours, theirs)
    print(f"MPU-6050, leave one out: calibfit {ours:.3f} mg, unweighted {theirs:.3f} mg")


def test_mpu6050_held_out_expectation_is_honest(real_data_dir: Path) -> None:
    """Leave one window out: validate's expected norm residual against the observed one.

    Eleven folds: the observed RMS over the expected has a sampling spread of about
    1/√22 ≈ 0.21, so 0.37–1.64 is ±3 of it about 1 (measured 0.65: the pooled noise
    factor overstates the still period's error, as ``calibfit noise`` shows).
    """
    from calibfit.app.pipeline import FitOptions, fit_windows  # the defaults, as `fit`
    from calibfit.checks.residuals import window_residual  # validate's expectation

    src = real_data_dir / "mpu6050_tomisuarez2" / "calibration_session.csv"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibfitWarning)
        recs = read_recordings([src])
        ws = list(collect_windows(recs))
        rows = [window_residual(fit_windows(ws[:i] + ws[i + 1:], recs[0],
                                            FitOptions(progress=False)), ws[i], None)
                for i in range(len(ws))]
    obs = np.sqrt(np.mean([r.norm_mg**2 for r in rows]))
    exp = np.sqrt(np.mean([r.expected_norm_mg**2 for r in rows]))
    assert 0.37 < obs / exp < 1.64, (obs, exp)
