"""The uncertainty report: text, HTML (read back and rendered in Chromium), PDF, CLI."""

from __future__ import annotations

import base64
import json
import math
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from conftest import good_calibration, six_face_recording, write_recording_file

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.io.coefficients import read_coefficients, write_coefficients
from calibfit.outputs.report import collect, fit_report, render_html
from calibfit.outputs.report._format import fmt_pair
from calibfit.outputs.report.html import notebook_html
from calibfit.outputs.report.tables import (
    Z95,
    band_from_covariance,
    band_from_samples,
    coefficient_rows,
    correlations,
)

TEMPS = (-10.0, 10.0, 35.0, 60.0)


# ----------------------------------------------------------------------------- builders
def _gauge_calibration() -> Calibration:
    """A sensor-x-xy calibration with one free term whose std is 0 and a known correlation."""
    terms = model.identity_terms(scale=-208.8, bias=[5.0, -3.0, 8.0])
    terms[[2, 4, 5], 0] = [1e-3, -2e-3, 5e-4]
    std = np.zeros((12, 4))
    std[[2, 4, 5], 0] = 1e-5
    std[6:9, 0] = 0.01
    std[9:11, 0] = 0.05  # B_Z.0 left at std 0: "could not be estimated"
    cov = np.diag(std.reshape(-1) ** 2)
    i, j = model.TERM_NAMES.index("S_X.0"), model.TERM_NAMES.index("B_X.0")
    cov[i, j] = cov[j, i] = 0.8 * 0.01 * 0.05
    return Calibration(
        sensor_id="gauge-1", raw_units="counts", frame="sensor-x-xy", b_d=np.zeros(3),
        terms=terms, std=std, uncertainty_method="laplace", covariance=cov,
        fit={"estimate": "tumble", "chi2": 3.2, "dof": 3, "warnings": ["a test warning"]},
        provenance={"calibfit_version": "0.1.0", "seed": 7},
    )


@pytest.fixture(scope="module")
def fitted(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A thermal fit of six-face tumbles at 4 temperatures, and a held-out tumble."""
    from calibfit.app.pipeline import FitOptions, fit_files

    d = tmp_path_factory.mktemp("report")
    recs = [six_face_recording(f"t{i}", seed=10 + i, n_per_pose=150, temperature_c=t)
            for i, t in enumerate(TEMPS)]  # fmt: skip
    data = write_recording_file(d / "tumbles.h5", recs)
    held = write_recording_file(d / "held.h5", [six_face_recording("held", seed=99, n_per_pose=150,
                                                                   temperature_c=20.0)])
    cal = fit_files([data], FitOptions(mcmc=False, progress=False))
    write_coefficients(cal, d / "coeffs.json")
    return {"dir": d, "data": data, "held": held, "coeffs": d / "coeffs.json"}


# ----------------------------------------------------------------------------- numbers
@pytest.mark.parametrize("value, std", [(-208.84325, 0.011275), (1.2345e-3, 5.7e-6),
                                        (3.3e-5, 1.9e-7), (62.0673, 0.0142), (-0.0019, 6.3e-6),
                                        (12.5, 0.0), (0.0, 0.0), (4.2e7, 31.0)])  # fmt: skip
def test_fmt_pair_rounds_value_to_the_place_of_a_two_digit_std(value: float, std: float) -> None:
    v, s = fmt_pair(value, std)
    unit = _last_digit_unit(v)
    assert abs(float(v) - value) <= 0.5 * unit * (1 + 1e-9)
    if std > 0:
        assert len(s.split("e")[0].replace(".", "").lstrip("0")) == 2  # two significant digits
        assert unit <= std  # the value keeps every digit the std makes meaningful
        assert abs(float(s) - std) <= 0.05 * std
    else:
        assert s == "0"


def _last_digit_unit(text: str) -> float:
    """The value of one unit in the last printed digit of a number."""
    mant, _, exp = text.partition("e")
    dec = len(mant.split(".")[1]) if "." in mant else 0
    return 10.0 ** (-dec + (int(exp) if exp else 0))


def test_rows_say_gauge_not_fitted_and_missing_uncertainty() -> None:
    rows = {r.term_name: r for r in coefficient_rows(_gauge_calibration())}
    assert len(rows) == 48
    assert {rows[f"{n}.0"].status for n in model.GAUGE_FIXED} == {"gauge"}
    assert rows["B_Z.0"].status == "no-std"
    assert rows["S_X.1"].status == "not-fitted"
    assert rows["S_X.0"].status == "free"
    r = rows["S_X.0"]
    assert r.low == pytest.approx(r.value - Z95 * r.std) and r.high == pytest.approx(
        r.value + Z95 * r.std)  # fmt: skip
    assert r.relative_pct == pytest.approx(100 * 0.01 / 208.8)


def test_correlations_come_from_the_covariance() -> None:
    corr = correlations(_gauge_calibration(), 0.5)
    assert [(c.a, c.b) for c in corr] == [("S_X.0", "B_X.0")]
    assert corr[0].rho == pytest.approx(0.8, rel=1e-12)
    assert correlations(_gauge_calibration(), 0.85) == ()


def test_text_report_lists_values_correlations_gauge_and_warnings() -> None:
    text = fit_report(_gauge_calibration())
    assert "M_XY.0  = 0 (fixed by the sensor-x-xy gauge)" in text
    assert "B_Z.0   = 8.000000 counts +/- 0 (uncertainty could not be estimated)" in text
    v, s = fmt_pair(-208.8, 0.01)
    assert f"S_X.0   = {v} +/- {s} counts/(m/s^2) (0.0048%)" in text
    assert "C(S_X.0, B_X.0) = +0.800" in text
    assert "a test warning" in text
    assert "χ²/dof" not in text or "3.2" in text


def test_band_from_covariance_matches_posterior_draws() -> None:
    """The analytic band equals the quantiles of Gaussian draws, within their sampling error."""
    cal = read_coefficients_like_thermal()
    grid = np.array([-20.0, 25.0, 70.0])
    centre, lo, hi = band_from_covariance(cal, "B_X", grid)
    rng = np.random.default_rng(5)
    i = model.COEFF_NAMES.index("B_X")
    block = cal.covariance[i * 4 : i * 4 + 4, i * 4 : i * 4 + 4]
    n = 40_000
    draws = rng.multivariate_normal(cal.terms[i], block, size=n)
    _, qlo, qhi = band_from_samples(draws, grid)
    sd = (hi - lo) / (2 * Z95)
    # standard error of a 2.5 % sample quantile of a normal: sqrt(p(1-p)/n) / φ(z)
    se = np.sqrt(0.025 * 0.975 / n) / (np.exp(-Z95**2 / 2) / np.sqrt(2 * np.pi)) * sd
    assert np.all(np.abs(qlo - lo) < 4 * se) and np.all(np.abs(qhi - hi) < 4 * se)
    assert np.allclose(centre, model.eval_cubic(cal.terms[i], grid))


def read_coefficients_like_thermal() -> Calibration:
    terms = good_calibration().terms.copy()
    terms[9] = [12.0, 0.05, -1e-4, 2e-6]
    sd = np.array([0.05, 2e-3, 5e-5, 1e-6])
    rho = np.array([[1, .2, -.6, .1], [.2, 1, .1, -.6], [-.6, .1, 1, .2], [.1, -.6, .2, 1]])
    cov = np.zeros((48, 48))
    cov[36:40, 36:40] = rho * np.outer(sd, sd)
    std = np.zeros((12, 4))
    std[9] = sd
    return Calibration(sensor_id="t", raw_units="counts", frame="reference", b_d=np.zeros(3),
                       terms=terms, std=std, uncertainty_method="laplace", covariance=cov,
                       valid_temperature_c=(-20.0, 70.0))  # fmt: skip


# ----------------------------------------------------------------------------- HTML
class _Cells(HTMLParser):
    """Collects the coefficient-table cells, every img src and every href/src."""

    def __init__(self) -> None:
        super().__init__()
        self.cells: dict[tuple[str, str], tuple[str, str]] = {}
        self.imgs: list[str] = []
        self.links: list[str] = []
        self._open: tuple[str, str, str] | None = None
        self._text = ""

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a.get("src", ""))
        for k in ("src", "href"):
            if k in a:
                self.links.append(a[k] or "")
        if tag == "td" and "data-term" in a:
            self._open = (a["data-term"], a["data-field"], a["data-exact"])
            self._text = ""

    def handle_data(self, data):
        if self._open is not None:
            self._text += data

    def handle_endtag(self, tag):
        if tag == "td" and self._open is not None:
            term, fld, exact = self._open
            self.cells[(term, fld)] = (self._text.strip(), exact)
            self._open = None


def _check_table_against_json(page: str, coeffs: Path) -> None:
    doc = json.loads(coeffs.read_text())
    p = _Cells()
    p.feed(page)
    for name in model.COEFF_NAMES:
        for k in range(4):
            term = f"{name}.{k}"
            for fld, src in (("value", doc["coefficients"]), ("std", doc["uncertainty"]["std"])):
                text, exact = p.cells[(term, fld)]
                truth = src[name][k]
                assert float(exact) == truth, (term, fld)  # exact digits in data-exact
                if text != "0" or truth != 0:
                    assert abs(float(text) - truth) <= 0.5 * _last_digit_unit(text) * (
                        1 + 1e-9), (term, fld, text, truth)  # fmt: skip


def test_html_table_reads_back_as_the_coefficient_file(fitted: dict[str, Path]) -> None:
    cal = read_coefficients(fitted["coeffs"])
    page = render_html(collect(cal, coeffs_path=fitted["coeffs"]))
    _check_table_against_json(page, fitted["coeffs"])
    _check_table_against_json(notebook_html(cal), fitted["coeffs"])
    assert "<img" not in notebook_html(cal)


def test_ipython_shows_a_calibration_as_its_table(fitted: dict[str, Path]) -> None:
    from IPython.core.interactiveshell import InteractiveShell

    import calibfit

    cal = read_coefficients(fitted["coeffs"])
    shell = InteractiveShell.instance()
    try:
        calibfit._register_notebook_display(shell)
        data, _ = shell.display_formatter.format(cal)
    finally:
        InteractiveShell.clear_instance()
    assert data["text/html"] == notebook_html(cal)


def test_html_is_self_contained_with_every_section(fitted: dict[str, Path]) -> None:
    cal = read_coefficients(fitted["coeffs"])
    d = collect(cal, coeffs_path=fitted["coeffs"], data=[fitted["data"]],
                heldout=[fitted["held"]])  # fmt: skip
    page = render_html(d)
    p = _Cells()
    p.feed(page)
    assert len(p.imgs) >= 4
    for src in p.imgs:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert all(x.startswith(("data:", "#")) for x in p.links), p.links
    assert not re.search(r"<script|<link|@import|url\(", page)
    for sec in ("coefficients", "correlations", "data", "thermal", "validation", "provenance"):
        assert f'id="{sec}"' in page
    for path, sha in d.inputs:
        assert sha in page and path in page
    for inp in cal.provenance["inputs"]:
        assert inp["sha256"] in page
    # per-window residuals agree with the fit's own (same windows, same model)
    fit_rows = {(w["recording"], w["start"]): w["norm_residual_mg"] for w in cal.fit["windows"]} \
        if "windows" in cal.fit else {}  # fmt: skip
    for r in d.residuals:
        key = (r.recording, int(r.key.split("[")[1].split(":")[0]))
        if key in fit_rows:
            assert r.norm_mg == pytest.approx(fit_rows[key], abs=1e-6)
    assert len(d.residuals) == 6 * len(TEMPS)
    assert d.validation is None or "recordings" in d.validation


def test_report_without_stage1_or_samples_says_so() -> None:
    d = collect(read_coefficients_like_thermal())
    assert any("stage-1" in n for n in d.notes)
    page = render_html(d)
    assert 'id="thermal"' in page and "from the covariance" in page


# ----------------------------------------------------------------------------- browser
def _chromium(*args: str, tmp: Path) -> subprocess.CompletedProcess:
    exe = shutil.which("chromium")
    return subprocess.run(
        [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         f"--user-data-dir={tmp / 'profile'}", "--hide-scrollbars", *args],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip


@pytest.mark.skipif(shutil.which("chromium") is None, reason="chromium is not installed")
def test_report_renders_in_a_real_browser(fitted: dict[str, Path], tmp_path: Path) -> None:
    from PIL import Image

    out = tmp_path / "report.html"
    status = _cli_main(["report", str(fitted["coeffs"]), "--data", str(fitted["data"]),
                        "--validate", str(fitted["held"]), "-o", str(out)])  # fmt: skip
    assert status == 0
    page = out.read_text()
    n_img = page.count("<img ")
    probe = tmp_path / "probe.html"
    probe.write_text(page.replace("</body>", (
        "<script>window.addEventListener('load',()=>{const im=[...document.images];"
        "document.body.setAttribute('data-images',im.filter(i=>i.complete&&i.naturalWidth>0)"
        ".length+'/'+im.length)})</script></body>")))  # fmt: skip
    dom = _chromium("--virtual-time-budget=5000", "--dump-dom", probe.as_uri(), tmp=tmp_path)
    m = re.search(r'data-images="(\d+)/(\d+)"', dom.stdout)
    assert m, dom.stderr[-2000:]
    assert int(m.group(2)) == n_img > 0
    assert int(m.group(1)) == n_img, "some images did not load"
    shot = tmp_path / "shot.png"
    _chromium("--run-all-compositor-stages-before-draw", "--virtual-time-budget=5000",
              f"--screenshot={shot}", "--window-size=1280,4000", out.as_uri(), tmp=tmp_path)
    img = np.asarray(Image.open(shot).convert("L"), dtype=float)
    assert img.shape == (4000, 1280)
    ink = img < 200
    assert ink.mean() > 0.02, "screenshot is (nearly) blank"
    assert ink[:400].any() and ink[-1000:].any(), "text or figures missing top or bottom"


# ----------------------------------------------------------------------------- command line
def _cli_main(argv: list[str]) -> int:
    from calibfit.cli import main

    return main(argv)


def test_cli_text_html_pdf_and_errors(fitted: dict[str, Path], cli, tmp_path: Path) -> None:
    c = str(fitted["coeffs"])
    status, out, _ = cli("report", c)
    assert status == 0 and out == fit_report(read_coefficients(c))
    status, _, err = cli("report", c, "-o", tmp_path / "r.html", "--pdf")
    assert status == 0, err
    assert (tmp_path / "r.html").read_text().startswith("<!DOCTYPE html>")
    assert (tmp_path / "r.pdf").read_bytes()[:5] == b"%PDF-"
    status, _, err = cli("report", c, "-o", tmp_path / "only.pdf")
    assert status == 0 and (tmp_path / "only.pdf").read_bytes()[:5] == b"%PDF-"
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "something else"}')
    keep = tmp_path / "keep.html"
    keep.write_text("old")
    status, _, err = cli("report", bad, "-o", keep)
    assert status == 2 and err.startswith("calibfit: error:") and "format" in err
    assert err.count("\n") == 1 and keep.read_text() == "old"
    status, _, err = cli("report", c, "--corner", "Q_X", "-o", keep)
    assert status == 2 and "Q_X" in err and keep.read_text() == "old"
    status, _, err = cli("report", c, "-o", fitted["coeffs"])
    assert status == 2 and "overwrite" in err


# ----------------------------------------------------------------------------- real chain
def test_synth_fit_report_chain(cli, tmp_path: Path) -> None:
    """calibfit synth → fit (MCMC, samples file) → report with posterior, corner and checks."""
    t, held, c, r = (tmp_path / n for n in ("t.h5", "held.h5", "c.json", "r.html"))
    assert cli("synth", "--scenario", "thermal-plateaus", "--seed", "3",
               "--temperatures=-20,5,30,60", "--poses", "6", "--hold", "1.5", "--rate", "100",
               "-o", t)[0] == 0  # fmt: skip
    assert cli("synth", "--scenario", "rig6", "--unit-seed", "3", "--seed", "4",
               "--temperature", "40", "--hold", "1.5", "--rate", "100", "-o", held)[0] == 0
    status, _, err = cli("fit", t, "-o", c, "--seed", "1", "--quiet")
    assert status == 0, err
    status, _, err = cli("report", c, "--data", t, "--validate", held, "-o", r)
    assert status == 0, err
    page = r.read_text()
    cal = read_coefficients(c)
    _check_table_against_json(page, c)
    assert 'id="posterior"' in page and "corner plot of" in page
    assert "stage-1 residuals from the cubic" in page
    assert "Overall verdict" in page
    for w in cal.fit.get("warnings", []):
        assert _html_escape(w) in page
    # the MCMC credible intervals of the file are the table's intervals
    mc = cal.fit["mcmc"]["B_X"]
    lo, _ = fmt_pair(mc["q025"][0], cal.std[9, 0])
    assert f"[{lo}," in page
    assert math.isfinite(cal.fit["norm_residual_mg_rms"])


def _html_escape(s: str) -> str:
    import html

    return html.escape(s, quote=True)


def test_cross_validation_section_shows_every_plateau(cli, tmp_path: Path) -> None:
    """--cross-validate: one row per plateau, the numbers of an independent refit."""
    import warnings

    from calibfit.app.pipeline import FitOptions, collect_windows
    from calibfit.checks.holdout import cross_validate_temperatures
    from calibfit.io.readers import read_recordings

    data = tmp_path / "t.h5"
    status, _, err = cli("synth", "--scenario", "thermal-plateaus", "--seed", "2", "-o", data,
                         "--set", "temperatures=[-30,0,30,60]", "--set", "schedule=faces18")
    assert status == 0, err
    coeffs = tmp_path / "c.json"
    assert cli("fit", data, "-o", coeffs, "--no-mcmc", "--quiet")[0] == 0
    out = tmp_path / "r.html"
    status, _, err = cli("report", coeffs, "--data", data, "--cross-validate", "-o", out)
    assert status == 0, err
    html = out.read_text()
    assert 'id="cross-validation"' in html
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        recs = read_recordings(data)
        cv = cross_validate_temperatures(collect_windows(recs),
                                         FitOptions(mcmc=False, progress=False),
                                         sensor=recs[0], recordings=recs)
    section = html.split('id="cross-validation"')[1].split("</section>")[0]
    assert section.count("<tr>") == 1 + len(cv.folds) == 5
    for fold in cv.folds:  # each fold's norm residual, to the 3 digits shown
        assert f"{fold.validation.norm_rms_mg:.3g}" in section
