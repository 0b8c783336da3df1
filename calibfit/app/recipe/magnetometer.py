"""A recipe's ``[magnetometer]`` table: the same recordings' magnetometer, beside the gyro.

A whole-IMU recipe fits its ``[model]`` sensor (the hand-tumble gyroscope,
which also writes the accelerometer file ``model.accel_out``) and then, when
the recipe has a ``[magnetometer]`` table, the magnetometer of the same
``inputs.fit`` files, aligned to that accelerometer file (``calibfit fit
--sensor magnetometer --accel ACCEL.json``: hard and soft iron from the
field's norm, then the rotation and dip jointly), validated on the same
``inputs.heldout`` files (``calibfit validate``) and reported on its own
(``report``). Its keys:

``coefficients`` (required)
    The magnetometer's coefficient file.
``accel``
    The accelerometer file it is aligned to; default ``model.accel_out``.
``report``
    Its report (HTML, or PDF by suffix).

Every other fit option (``[windows]``, ``[mcmc]``, …) is the recipe's; the
MCMC samples file goes beside the magnetometer's coefficient file unless
``mcmc.samples = false``. An export reads the magnetometer's file with
``coefficients = "mag"``.
"""

from __future__ import annotations

from calibfit.app.jobs import samples_beside
from calibfit.app.recipe.document import Recipe
from calibfit.app.recipe.options import given_values
from calibfit.app.recipe.schema import RecipeError
from calibfit.core.options import FitOptions

__all__ = ["MAG", "mag_accel", "mag_coefficients", "mag_fit_values", "mag_report"]

#: The recipe section of the magnetometer fit.
MAG = "magnetometer"


def mag_coefficients(r: Recipe) -> str | None:
    """The magnetometer's coefficient file (None: the recipe has no ``[magnetometer]``)."""
    tab = r.section(MAG)
    return str(r.resolve(str(tab["coefficients"]))) if tab else None


def mag_report(r: Recipe) -> str | None:
    """The magnetometer's report file, if the recipe asks for one."""
    tab = r.section(MAG)
    return str(r.resolve(str(tab["report"]))) if "report" in tab else None


def mag_accel(r: Recipe) -> str:
    """The accelerometer file the magnetometer is aligned to.

    Raises
    ------
    RecipeError
        Neither ``magnetometer.accel`` nor ``model.accel_out`` names one.
    """
    tab = r.section(MAG)
    accel = tab.get("accel", r.section("model").get("accel_out"))
    if accel is None:
        raise RecipeError("needs magnetometer.accel or model.accel_out (the accelerometer "
                          "file the magnetometer is aligned to)", file=r.where,
                          field="magnetometer.accel")
    return str(r.resolve(str(accel)))


def mag_fit_values(r: Recipe) -> dict[str, object]:
    """The magnetometer fit's option values: the recipe's, with its own sensor, accel, samples."""
    given = given_values(FitOptions, r)
    given.pop("accel_out", None)
    out = mag_coefficients(r)
    assert out is not None  # only called for a recipe with [magnetometer]
    samples = None if "thermal.samples" in given and given["thermal.samples"] is None \
        else samples_beside(out)
    return {**given, "sensor": "magnetometer", "accel": mag_accel(r),
            "thermal.samples": samples}

