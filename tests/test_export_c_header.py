"""The C header: compiles warning-free as C99 and matches calibfit.core.model.forward."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest
from test_export_common import make_cal

from calibfit.core import model
from calibfit.outputs.export import format_module, render_checked
from calibfit.outputs.export._loss import G0, sphere_directions

CC = shutil.which("gcc") or shutil.which("cc")
FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
#: Stricter checks a firmware build may add; the header passes them too.
EXTRA = ["-Wconversion", "-Wdouble-promotion", "-Wshadow", "-Wunused"]
FLT_EPSILON = float(np.finfo(np.float32).eps)
u = FLT_EPSILON / 2  # unit roundoff

MAIN = r"""
#include <stdio.h>
#include "calib.h"
int main(void)
{
    double r[3], t, a[3];
    float rf[3], af[3];
    while (scanf("%lf %lf %lf %lf", &r[0], &r[1], &r[2], &t) == 4) {
        int i;
        for (i = 0; i < 3; ++i) rf[i] = (float)r[i];
        calibfit_correct(r, t, a);
        calibfit_correct_f(rf, (float)t, af);
        printf("%.17g %.17g %.17g %.9g %.9g %.9g %d\n", a[0], a[1], a[2],
               (double)af[0], (double)af[1], (double)af[2], calibfit_is_extrapolated(t));
    }
    return 0;
}
"""
#: A second translation unit that includes the header and uses nothing of it.
OTHER = (
    '#include "calib.h"\nint calibfit_other_unit(void);\n'
    "int calibfit_other_unit(void) { return 1; }\n"
)

TEMPS = (-60.0, -40.0, 0.0, 25.0, 60.0, 85.0, 110.0)  # inside and outside -40 … 85 °C

pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler (gcc or cc)")


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    cal = make_cal(21)
    text, _, _ = render_checked(cal, "c-header")
    d = tmp_path_factory.mktemp("cheader")
    (d / "calib.h").write_text(text)
    (d / "main.c").write_text(MAIN)
    (d / "other.c").write_text(OTHER)
    exe = d / "main"
    res = subprocess.run(
        [CC, *FLAGS, *EXTRA, "-o", str(exe), "main.c", "other.c"],
        cwd=d,
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    return cal, exe, text


def _run(exe, raw, temps):
    lines = "".join(
        f"{r[0]:.17g} {r[1]:.17g} {r[2]:.17g} {t:.17g}\n" for r, t in zip(raw, temps, strict=True)
    )
    out = subprocess.run([str(exe)], input=lines, capture_output=True, text=True, check=True).stdout
    arr = np.array([[float(v) for v in line.split()] for line in out.splitlines()])
    return arr[:, 0:3], arr[:, 3:6], arr[:, 6].astype(int)


def _cases(cal):
    dirs = sphere_directions(40)
    raw, temps = [], []
    for t in TEMPS:
        v = model.inverse(G0 * dirs, cal.terms, t, cal.b_d)
        raw.append(v.astype(np.float32).astype(float))  # both variants see the same raw values
        temps.extend([float(np.float32(t))] * len(dirs))
    return np.vstack(raw), np.array(temps)


def float_bound(cal, raw, temps):
    """First-order bound of the float variant's error, from FLT_EPSILON and the condition.

    Horner on float tables: |δC| ≤ u·(7·Σ|C_k||ΔT|ᵏ + 2|T|·Σ k|C_k||ΔT|ᵏ⁻¹); the numerator
    B_D + B − V loses u·3·(|B_D| + |B| + |V|) (cancellation: its condition is
    (|B_D| + |B| + |V|)/|B_D + B − V|); the division adds |u_j|·(|δS|/|S| + u); the
    3-term sums with M add 2u·Σ|M_ij u_j|.
    """
    out = np.zeros_like(raw)
    for n, (v, t) in enumerate(zip(raw, temps, strict=True)):
        dt = abs(t - 25.0)
        p = dt ** np.arange(4)
        dp = np.array([0.0, 1.0, 2 * dt, 3 * dt * dt])
        c = model.coefficients_at(cal.terms, t)
        ec = u * (7 * np.abs(cal.terms) @ p + 2 * abs(t) * np.abs(cal.terms) @ dp)
        M, S, B = model.unpack(c)
        _, eS, eB = model.unpack(ec)
        eM = np.abs(model.unpack(ec)[0] - np.eye(3)) * (1 - np.eye(3))
        num = cal.b_d + B - v
        uu = num / S
        dnum = 3 * u * (np.abs(cal.b_d) + np.abs(B) + np.abs(v)) + eB
        du = dnum / np.abs(S) + np.abs(uu) * (eS / np.abs(S) + u)
        out[n] = np.abs(M) @ du + eM @ np.abs(uu) + 2 * u * np.abs(M) @ np.abs(uu)
    return out


def test_double_variant_matches_forward(built):
    cal, exe, _ = built
    raw, temps = _cases(cal)
    a, _, _ = _run(exe, raw, temps)
    ref = np.array(
        [model.forward(r, cal.terms, t, cal.b_d) for r, t in zip(raw, temps, strict=True)]
    )
    scale = np.linalg.norm(ref, axis=1, keepdims=True)
    assert np.max(np.abs(a - ref) / scale) < 1e-12


def test_float_variant_within_float_precision(built):
    cal, exe, _ = built
    raw, temps = _cases(cal)
    _, af, _ = _run(exe, raw, temps)
    ref = np.array(
        [model.forward(r, cal.terms, t, cal.b_d) for r, t in zip(raw, temps, strict=True)]
    )
    bound = float_bound(cal, raw, temps)
    assert np.all(np.abs(af - ref) <= 2 * bound)
    # and the bound is tight enough to mean something: float32 is worse than double here
    assert np.max(np.abs(af - ref)) > 1e-9
    assert np.max(bound) < 1e-3  # < 0.1 mg


def test_extrapolation_flag(built):
    cal, exe, _ = built
    raw, temps = _cases(cal)
    _, _, flag = _run(exe, raw, temps)
    expected = [cal.extrapolated(t) for t in temps]
    np.testing.assert_array_equal(flag, expected)
    assert flag.any() and not flag.all()


def test_header_round_trips_the_doubles(built):
    cal, _, text = built
    p = format_module("c-header").parse(text)
    np.testing.assert_array_equal(p["terms"], cal.terms)  # %.17g: bit for bit
    np.testing.assert_array_equal(p["b_d"], cal.b_d)
    np.testing.assert_array_equal(p["range"], cal.valid_temperature_c)
    assert "#ifndef CALIBFIT_COEFFICIENTS_H" in text and cal.sensor_id in text
    assert '"calibfit_version": "test"' in text  # provenance in the comment header


def test_hostile_sensor_id_stays_inside_comments_and_strings(tmp_path):
    cal = make_cal(22)
    from calibfit.core.calibration import Calibration

    cal = Calibration(
        'x*/ "q"\\ ??= é',
        cal.raw_units,
        cal.frame,
        cal.b_d,
        cal.terms,
        cal.std,
        cal.uncertainty_method,
        valid_temperature_c=None,
    )
    text, _, _ = render_checked(cal, "c-header")
    (tmp_path / "calib.h").write_text(text)
    (tmp_path / "t.c").write_text(
        '#include "calib.h"\nconst char *id(void);\n'
        "const char *id(void) { return CALIBFIT_SENSOR_ID; }\n"
    )
    res = subprocess.run(
        [CC, *FLAGS, *EXTRA, "-c", "t.c", "-o", "t.o"], cwd=tmp_path, capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr
    assert "#define CALIBFIT_HAS_T_RANGE 0" in text
