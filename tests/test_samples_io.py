"""The samples file: one Posterior type, one layout, written and read back exactly.

:func:`calibfit.io.samples.write_samples` writes the stage-2 posterior of a
thermal fit; :func:`calibfit.io.samples.load_posterior` reads that layout and
nothing else: any other file is refused with a :class:`CalibfitError` naming
it, and a missing one reads as None (a report never fails for want of samples).
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest

from calibfit.core import model
from calibfit.core.errors import CalibfitError, FitQualityWarning
from calibfit.fit.mcmc import MCMCOptions, sample_linear
from calibfit.io.samples import (
    FORMAT,
    CoefficientPosterior,
    Posterior,
    load_posterior,
    write_samples,
)

T = np.array([-40.0, -20.0, 0.0, 25.0, 45.0, 65.0, 85.0]) - 25.0


def _sampled(name: str, order: int, seed: int, *, scatter: bool) -> CoefficientPosterior:
    rng = np.random.default_rng(seed)
    X = np.vander(T, order + 1, increasing=True)
    var = (0.01 * (1 + rng.random(T.size))) ** 2
    y = X @ np.linspace(-209.0, 1e-4, order + 1) + rng.normal(0, np.sqrt(var))
    return sample_linear(X, y, var, rng=rng, names=tuple(f"{name}.{k}" for k in range(order + 1)),
                         extra_scatter=scatter, options=MCMCOptions(n_walkers=16, max_steps=2000),
                         label=name)  # fmt: skip


@pytest.fixture(scope="module")
def posterior() -> Posterior:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FitQualityWarning)  # short chains: not the point here
        coeffs = {"S_X": _sampled("S_X", 3, 1, scatter=True),
                  "B_Y": _sampled("B_Y", 1, 2, scatter=False)}
    G = T.size
    rng = np.random.default_rng(3)
    return Posterior(coefficients=coeffs, group_temperature_c=T + 25.0,
                     group_values=rng.normal(size=(G, 12)), group_std=rng.random((G, 12)),
                     sensor_id="SYN-1", estimate="two-stage")  # fmt: skip


def test_round_trip_is_exact(posterior: Posterior, tmp_path: Path) -> None:
    path = tmp_path / "s.samples.h5"
    write_samples(path, posterior)
    back = load_posterior(path)
    assert back is not None and back.path == str(path)
    assert (back.sensor_id, back.estimate) == ("SYN-1", "two-stage")
    for arr in ("group_temperature_c", "group_values", "group_std"):
        np.testing.assert_array_equal(getattr(back, arr), getattr(posterior, arr))
    assert list(back.coefficients) == list(posterior.coefficients)
    for name, p in posterior.coefficients.items():
        q = back.coefficients[name]
        # every field is stored (n_effective is recomputed from them, to the bit), but
        # the sampler's warnings, which the coefficient file's fit.warnings keeps
        assert q.warnings == ()
        for f in dataclasses.fields(p):
            if f.name != "warnings":
                np.testing.assert_array_equal(getattr(q, f.name), getattr(p, f.name),
                                              err_msg=f"{name}.{f.name}")
        assert q.diagnostics() == p.diagnostics()


def test_flat_draws_pad_the_terms_and_leave_out_the_scatter(posterior: Posterior) -> None:
    flat = posterior.flat
    assert set(flat) == {"S_X", "B_Y"}
    s = posterior.coefficients["S_X"]
    assert s.names[-1] == "scatter" and flat["S_X"].shape == (s.samples.shape[0], model.N_TERMS)
    np.testing.assert_array_equal(flat["S_X"], s.samples[:, :4])
    b = posterior.coefficients["B_Y"]
    np.testing.assert_array_equal(flat["B_Y"][:, :2], b.samples)
    assert np.all(flat["B_Y"][:, 2:] == 0.0)


def test_a_missing_file_reads_as_none(tmp_path: Path) -> None:
    assert load_posterior(tmp_path / "absent.h5") is None


def _foreign_chain(path: Path) -> None:
    """A layout calibfit never wrote (an emcee chain over the 48 terms)."""
    with h5py.File(path, "w") as fh:
        fh.create_dataset("chain", data=np.zeros((10, 8, len(model.TERM_NAMES))))


def _newer(path: Path, posterior: Posterior) -> None:
    write_samples(path, posterior)
    with h5py.File(path, "a") as fh:
        fh.attrs["format_version"] = 2


def _misnamed(path: Path, posterior: Posterior) -> None:
    write_samples(path, posterior)
    with h5py.File(path, "a") as fh:
        fh["posterior/B_Y"].attrs["names"] = ["B_Y.0", "B_Y.3"]


def _nan(path: Path, posterior: Posterior) -> None:
    write_samples(path, posterior)
    with h5py.File(path, "a") as fh:
        d = fh["posterior/S_X/samples"]
        d[0, 0] = np.nan


@pytest.mark.parametrize(("make", "field", "words"), [
    (lambda p, post: _foreign_chain(p), "format", "not a calibfit samples file"),
    (lambda p, post: p.write_text("not hdf5"), None, "not a readable HDF5"),
    (_newer, "format_version", "format_version 2"),
    (_misnamed, "posterior/B_Y/samples", "do not match"),
    (_nan, "posterior/S_X/samples", "NaN"),
])  # fmt: skip
def test_any_other_file_is_refused(make, field, words, posterior: Posterior,
                                   tmp_path: Path) -> None:
    path = tmp_path / "other.h5"
    make(path, posterior)
    with pytest.raises(CalibfitError, match=words) as info:
        load_posterior(path)
    assert info.value.file == str(path) or Path(info.value.file) == path
    assert info.value.field == field


def test_the_written_file_says_what_it_is(posterior: Posterior, tmp_path: Path) -> None:
    path = tmp_path / "s.h5"
    write_samples(path, posterior)
    with h5py.File(path) as fh:
        assert fh.attrs["format"] == FORMAT and fh.attrs["format_version"] == 1
        assert list(fh.attrs["coefficient_names"]) == list(model.COEFF_NAMES)
        assert set(fh["posterior"]) == {"S_X", "B_Y"}


def test_a_report_goes_on_without_a_foreign_samples_file(tmp_path: Path) -> None:
    from conftest import good_calibration

    from calibfit.io.coefficients import write_coefficients
    from calibfit.outputs.report.build import collect

    cal = dataclasses.replace(good_calibration(), fit={"samples_file": "other.h5"})
    coeffs = tmp_path / "c.json"
    write_coefficients(cal, coeffs)
    _foreign_chain(tmp_path / "other.h5")
    d = collect(cal, coeffs_path=coeffs)
    assert d.posterior is None
    assert any("other.h5" in n and "unreadable" in n for n in d.notes)
