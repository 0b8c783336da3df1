"""``calibfit noise``'s chain: recording files → static stretch → Allan analysis → noise file.

:func:`noise_files` reads every recording of every file (the triad the
options name), characterises each (:func:`calibfit.windows.soak.characterise`)
and returns the results; :func:`noise_outputs` turns them into the noise
object and writes it and the figure.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from calibfit.core.noise_model import TERMS
from calibfit.core.options import NoiseOptions
from calibfit.core.options.table import as_record
from calibfit.io.noise_file import write_noise_file
from calibfit.io.readers import read_recordings
from calibfit.windows.noise_report import noise_document
from calibfit.windows.noise_terms import DEFAULT_TERMS
from calibfit.windows.soak import RecordingNoise, characterise

__all__ = ["fitted_terms", "noise_files", "noise_outputs"]


def fitted_terms(options: NoiseOptions) -> tuple[str, ...]:
    """The model terms the options fit (the ramp only with ``ramp``)."""
    return tuple(TERMS) if options.ramp else DEFAULT_TERMS


def noise_files(paths: Sequence[str | os.PathLike[str]], options: NoiseOptions | None = None
                ) -> tuple[RecordingNoise, ...]:
    """Characterise the noise of every recording of ``paths``.

    Parameters
    ----------
    paths : sequence of path
        Recording files, read as every verb reads them
        (:func:`calibfit.io.readers.read_recordings`: HDF5, CSV, flight logs;
        the ``sensor``'s triad as ``raw``, every recording must have it).
    options : NoiseOptions, optional

    Returns
    -------
    tuple of RecordingNoise
        In file and recording order. Recording ``i`` (counting over all
        files) bootstraps with the seed ``[options.seed, i]``.
    """
    opts = options or NoiseOptions()
    terms = fitted_terms(opts)
    out = []
    for i, rec in enumerate(read_recordings(paths, sensor=opts.sensor)):
        rng = np.random.default_rng([opts.seed, i])
        out.append(characterise(rec, opts.windows, stretch=opts.stretch, sensor=opts.sensor,
                                n_boot=opts.bootstrap, rng=rng, terms=terms))
    return tuple(out)


def noise_outputs(results: Sequence[RecordingNoise], options: NoiseOptions, *,
                  output: str | os.PathLike[str] | None = None,
                  plot: str | os.PathLike[str] | None = None) -> dict:
    """The noise object; written to ``output`` and the figure to ``plot`` when given."""
    doc = noise_document(results, fitted_terms(options), as_record(options))
    if output is not None:
        write_noise_file(doc, output)
    if plot is not None:
        from calibfit.outputs.noise_plot import write_noise_plot  # matplotlib: only with --plot

        write_noise_plot(doc, plot)
    return doc
