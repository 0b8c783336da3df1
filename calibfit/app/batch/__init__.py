"""Fleet calibration: fit many units on Dask, one coefficient file each, and a fleet summary.

:func:`fit_fleet` (:mod:`calibfit.app.batch.run`) is the ``calibfit batch`` job:

1. :func:`scan_inputs` (:mod:`calibfit.app.batch.scan`) reads only metadata
   (HDF5 group attributes, CSV ``# key: value`` lines) and groups the
   recordings of every input by ``sensor_id`` across files: one
   :class:`UnitSpec` per unit.
2. A unit whose ``OUTDIR/<folder>/coefficients.json`` already matches its
   inputs (SHA-256), fit options and seed is skipped (:func:`up_to_date`;
   ``force`` refits).
3. The other units are fitted by :func:`fit_unit` (:mod:`calibfit.app.batch.unit`)
   on Dask distributed workers (a local cluster by default,
   :mod:`calibfit.app.batch.cluster`), each writing its own coefficient file
   (and report) atomically. A failing unit is recorded, never raised.
4. :func:`calibfit.outputs.fleet.write_fleet` writes ``fleet.csv``,
   ``fleet.json`` and ``fleet.html`` (coefficient distributions, robust-z
   outliers, failures).

Dask is imported only where a cluster is made (``calibfit --help`` never
imports this package). Every unit is fitted exactly as ``calibfit fit`` would
fit its files alone (:func:`calibfit.app.pipeline.fit_recordings`, with the
unit's seed from :func:`unit_seed`); only the provenance key ``batch`` is added.
"""

from calibfit.app.batch.run import fit_fleet
from calibfit.app.batch.scan import UnitSpec, safe_folder, scan_inputs
from calibfit.app.batch.unit import (
    REPORT_NAME,
    SAMPLES_NAME,
    fit_unit,
    unit_options,
    unit_seed,
    up_to_date,
)
from calibfit.outputs.fleet import COEFFS_NAME, FleetResult, UnitResult

__all__ = [
    "COEFFS_NAME",
    "REPORT_NAME",
    "SAMPLES_NAME",
    "FleetResult",
    "UnitResult",
    "UnitSpec",
    "fit_fleet",
    "fit_unit",
    "safe_folder",
    "scan_inputs",
    "unit_options",
    "unit_seed",
    "up_to_date",
]
