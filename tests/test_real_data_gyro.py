"""The hand-tumble gyroscope method on imucal's annotated session (skipped when absent).

The session (``../shared/real_data/imucal_annotated``) was recorded for the
Ferraris method: six static faces, then three full turns (``x_rot``,
``y_rot``, ``z_rot``) each about the axis that points up. Two facts about
it decide what the hand-tumble method can say, and the tests pin both:

- the faces are spliced segments: gravity flips between them while the
  gyroscope reads only noise, so those "motions" are not motions and are
  left out (named in the message);
- a full turn about the vertical carries gravity onto itself: it tells the
  gravity constraint nothing about scale or misalignment (Ferraris uses the
  known 360° instead).

So the method refuses ``M`` and ``S`` here, saying why, and what it can
check against imucal's Ferraris calibration ("a second opinion, not
truth") is the bias from the static windows. imucal's model is
``ω = R_g⁻¹K_g⁻¹(V − K_ga·a − b_g)``: its ``b_g`` is the bias at zero
specific force, ours the bias at the faces' mean specific force, so the
comparison adds ``K_ga·ā``. Tolerance: 4 standard deviations of our bias
(white noise of the window means plus the scatter between windows, the
method-of-moments τ² the fit uses) plus 0.05 counts for imucal's own
estimate (its bias comes from the same faces; half the scatter we allow
ourselves is a generous guess for it).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from calibfit.app.hand_gyro import accel_directions
from calibfit.app.pipeline import FitOptions, collect_windows, fit_recordings
from calibfit.core import model
from calibfit.core.errors import IdentifiabilityError
from calibfit.core.recording import Recording
from calibfit.fit.gyro_motion import build_problem, fit_gyro_motion
from calibfit.fit.gyro_problem import tau2

pytestmark = pytest.mark.real_data
RATE_HZ = 204.8


@pytest.fixture(scope="module")
def session():
    root = Path(__file__).resolve().parents[1].parent / "shared" / "real_data" / "imucal_annotated"
    if not root.is_dir():
        pytest.skip(f"real data folder {root} is absent")
    with open(root / "annotated_session.csv", newline="") as fh:
        rows = list(csv.reader(fh))[1:]
    order = np.argsort([int(r[1]) for r in rows])
    x = np.array([[float(v) for v in rows[i][2:]] for i in order])
    t = np.array([int(rows[i][1]) for i in order]) / RATE_HZ
    acc, gyr = x[:, :3], x[:, 3:]
    # the six faces as a rig: windows found by calibfit, each labelled by the axis it holds up
    found = collect_windows([Recording(name="s", sensor_id="imucal", sample_rate_hz=RATE_HZ,
                                       raw_units="counts", time=t, raw=acc)],
                            FitOptions().windows)
    pose = np.full(len(t), -1)
    for w in found:
        ax = int(np.argmax(np.abs(w.mean)))
        pose[w.start:w.stop] = 2 * ax + (0 if w.mean[ax] > 0 else 1)
    ref = np.zeros((6, 3))
    for ax in range(3):
        ref[2 * ax, ax], ref[2 * ax + 1, ax] = 1.0, -1.0
    rec = Recording(name="s", sensor_id="imucal", sample_rate_hz=RATE_HZ, raw_units="counts",
                    time=t, raw=acc, pose=pose, reference=ref)
    with pytest.warns(Warning):  # hand-held faces trusted as exact: χ² far above noise
        accel = fit_recordings([rec], FitOptions())
    windows = sorted(collect_windows([rec], FitOptions().windows), key=lambda w: w.start)
    reference = json.loads((root / "imucal_reference_calibration.json").read_text())
    return t, gyr, accel, windows, reference


def test_refuses_scale_and_misalignment_naming_the_spliced_faces(session) -> None:
    t, gyr, accel, windows, _ = session
    dirs = accel_directions(accel, windows, same_data=False)
    with pytest.raises(IdentifiabilityError) as err:
        fit_gyro_motion(t, gyr, [(w.start, w.stop) for w in windows], dirs)
    msg = str(err.value)
    assert "0 of 0 usable motions" in msg and "reads only noise" in msg and "spliced" in msg


def test_static_bias_agrees_with_imucal(session) -> None:
    t, gyr, accel, windows, ref = session
    dirs = accel_directions(accel, windows, same_data=False)
    prob, _ = build_problem(t, gyr, [(w.start, w.stop) for w in windows], dirs)
    c = prob.static_mean.mean(axis=0)
    W = prob.n_windows
    white = np.mean(np.diagonal(prob.static_cov, axis1=1, axis2=2), axis=0)
    p0 = np.concatenate([np.eye(3).ravel(), c])  # τ² needs K only for the Earth's rate (none)
    sigma = np.sqrt((white + tau2(prob, p0)) / W)
    a_mean = np.mean([w.mean for w in windows], axis=0)
    A = model.forward(a_mean, accel.terms, None, accel.b_d)  # mean specific force, m/s²
    imucal = np.asarray(ref["b_g"]) + np.asarray(ref["K_ga"]) @ A
    assert np.all(np.abs(c - imucal) <= 4 * sigma + 0.05), (c, imucal, sigma)
