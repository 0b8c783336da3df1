"""``calibfit report COEFFS.json [--also MORE.json] [--data INPUT...] -o report.html``.

Writes the uncertainty report of a coefficient file: a self-contained HTML
page (no external resource), or a PDF when the output ends in ``.pdf``;
``--pdf`` also writes the PDF beside the HTML. Without ``-o`` the text
report is printed to stdout. With ``--also`` (the unit's other sensors, one
file per sensor type) one report holds a part per sensor.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from calibfit.core.errors import CalibfitError
from calibfit.io.atomic import file_identity
from calibfit.io.outputs import plan_outputs

HELP = "write the uncertainty report of a coefficient file (HTML or PDF; text on stdout)"


def _threshold(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number in [0, 1), got {text!r}") from None
    if not 0.0 <= x < 1.0:
        raise argparse.ArgumentTypeError(f"must be between 0 and 1, got {text!r}")
    return x


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``report`` sub-parser."""
    p = sub.add_parser("report", help=HELP, description=HELP + ".")
    p.add_argument("coeffs", metavar="COEFFS.json", help="contract coefficient file")
    p.add_argument("--also", metavar="COEFFS.json", action="append", default=[],
                   help="the coefficient file of another sensor of the unit (repeatable, one per "
                   "sensor type): one report with a part per sensor, each reading its own "
                   "dataset (gyro, mag, raw) of --data and --validate")  # fmt: skip
    p.add_argument("--data", nargs="+", default=[], metavar="INPUT",
                   help="the recordings the fit used: adds the static-window timeline and the "
                   "per-window residuals")  # fmt: skip
    p.add_argument("--validate", nargs="+", default=[], metavar="HELDOUT",
                   help="held-out recordings: adds the validation section")
    p.add_argument("-o", "--output", metavar="FILE",
                   help="report file: HTML, or PDF when it ends in .pdf; without it the text "
                   "report goes to stdout")  # fmt: skip
    p.add_argument("--pdf", nargs="?", const=True, default=None, metavar="FILE",
                   help="also write a PDF (beside the HTML with suffix .pdf, or to FILE)")
    p.add_argument("--min-correl", type=_threshold, default=0.5, metavar="R",
                   help="list correlations with |ρ| above R (default 0.5)")
    p.add_argument("--corner", action="append", default=[], metavar="NAME",
                   help="draw a corner plot of coefficient NAME's terms (repeatable; default: "
                   "the two with the most correlated terms), when posterior samples exist")
    p.add_argument("--noise", default=None, metavar="NOISE.json",
                   help="a noise file (calibfit noise -o): adds the noise section "
                   "(docs/noise.md)")
    p.add_argument("--cross-validate", action="store_true",
                   help="with --data at several temperature plateaus: refit with each plateau "
                   "left out and show how well the others predict it (one fit per plateau)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Write the report; see :func:`calibfit.outputs.report.write_report`."""
    from calibfit.core.model import COEFF_NAMES  # reason: fast --help
    from calibfit.io.coefficients import read_coefficients  # reason: fast --help
    from calibfit.io.samples import samples_path  # reason: fast --help
    from calibfit.outputs.report import collect, fit_report, render_html  # reason: fast --help
    from calibfit.outputs.report.pdf import write_pdf  # reason: fast --help

    inputs = [("COEFFS.json", args.coeffs), *(("--data", p) for p in args.data),
              *(("--validate", p) for p in args.validate),
              *([("--noise", args.noise)] if args.noise else [])]
    for name in args.corner:
        if name not in COEFF_NAMES:
            raise CalibfitError(f"--corner {name}: not a coefficient (one of "
                                f"{', '.join(COEFF_NAMES)})")  # fmt: skip
    if args.also:
        return _run_unit(args, inputs)
    cal = read_coefficients(args.coeffs)
    if args.output is None and args.pdf in (None, True):
        if args.pdf is True:
            raise CalibfitError("--pdf without a FILE needs -o to know where to write")
        print(fit_report(cal, min_correl=args.min_correl), end="")
        if args.noise:
            from calibfit.io.noise_file import read_noise_file  # reason: fast --help
            from calibfit.outputs.report.noise_section import noise_text  # reason: fast --help

            print(noise_text(read_noise_file(args.noise).document), end="")
        if args.data or args.validate:
            d = collect(cal, coeffs_path=args.coeffs, data=args.data, heldout=args.validate,
                        cross_validate=args.cross_validate)
            if d.cross_validation is not None:
                print(_cross_validation_text(d.cross_validation), end="")
            for note in d.notes:
                print(f"note: {note}")
        return 0
    out, pdf_out = _output_paths(args)
    samples = ("the samples file COEFFS.json names",
               samples_path(cal.fit, Path(args.coeffs).parent))
    plan = plan_outputs(inputs=[*inputs, samples], outputs=[
        ("-o", out), ("--pdf", pdf_out if pdf_out is not out else None)])
    with plan.commit():  # the HTML and the PDF appear together
        d = collect(cal, coeffs_path=args.coeffs, data=args.data, heldout=args.validate,
                    cross_validate=args.cross_validate, noise=args.noise)
        corner = tuple(args.corner)
        if out is not None and out.suffix.lower() != ".pdf":
            from calibfit.io.atomic import atomic_write_text  # reason: fast --help

            atomic_write_text(out, render_html(d, min_correl=args.min_correl, corner=corner))
        elif out is not None:
            write_pdf(d, out, min_correl=args.min_correl, corner=corner)
        if pdf_out is not None and pdf_out is not out:
            write_pdf(d, pdf_out, min_correl=args.min_correl, corner=corner)
    return 0


def _run_unit(args: argparse.Namespace, inputs: list[tuple[str, str]]) -> int:
    """One report of the unit: COEFFS.json and every ``--also`` file, a part per sensor."""
    from calibfit.io.samples import samples_path  # reason: fast --help
    from calibfit.io.unit_coefficients import read_unit_coefficients  # reason: fast --help
    from calibfit.outputs.report import collect  # reason: fast --help
    from calibfit.outputs.report.unit import (  # reason: fast --help
        unit_text,
        write_unit_pdf,
        write_unit_report,
    )

    for flag, given in (("--cross-validate", args.cross_validate), ("--noise", args.noise)):
        if given:
            raise CalibfitError(f"{flag} is for one sensor's report: leave out --also (make "
                                "that sensor's own report)")  # fmt: skip
    paths = [args.coeffs, *args.also]
    cals = read_unit_coefficients(paths)
    inputs = [*inputs, *(("--also", p) for p in args.also)]
    samples = [(f"the samples file {p} names", samples_path(c.fit, Path(p).parent))
               for p, c in zip(paths, cals, strict=True)]
    if args.pdf is True and args.output is None:
        raise CalibfitError("--pdf without a FILE needs -o to know where to write")
    out, pdf_out = _output_paths(args)
    plan = plan_outputs(inputs=[*inputs, *samples], outputs=[
        ("-o", out), ("--pdf", pdf_out if pdf_out is not out else None)])
    with plan.commit():  # the HTML and the PDF appear together
        ds = [collect(c, coeffs_path=p, data=args.data, heldout=args.validate)
              for p, c in zip(paths, cals, strict=True)]
        kw = {"min_correl": args.min_correl, "corner": tuple(args.corner)}
        if out is None and pdf_out is None:
            print(unit_text(ds, min_correl=args.min_correl), end="")
        elif out is not None:
            write_unit_report(ds, out, **kw)
        if pdf_out is not None and pdf_out is not out:
            write_unit_pdf(ds, pdf_out, **kw)
    return 0


def _output_paths(args: argparse.Namespace) -> tuple[Path | None, Path | None]:
    """``-o`` and ``--pdf`` as paths: ``--pdf`` alone beside ``-o``; one PDF named twice is one."""
    out = Path(args.output) if args.output else None
    pdf_out = None
    if args.pdf is True:
        pdf_out = out.with_suffix(".pdf") if out.suffix.lower() != ".pdf" else out
    elif isinstance(args.pdf, str):
        pdf_out = Path(args.pdf)
    if out is not None and pdf_out is not None and out.suffix.lower() == ".pdf" \
            and file_identity(pdf_out) == file_identity(out):
        pdf_out = out  # the one PDF, named twice
    return out, pdf_out


def _cross_validation_text(cv: dict) -> str:
    def f(x: object) -> str:
        return "-" if x is None else f"{x:.3f}"

    lines = ["", "Leave-one-temperature-out cross-validation (end plateaus are extrapolated)",
             f"{'plateau °C':>10} {'held':>5} {'fitted':>6} {'norm mg':>8} {'expect':>7} "
             f"{'ref mg':>7}  verdict"]
    for fold in cv["folds"]:
        verdict = (f"fit failed: {fold['error']}" if fold.get("error") else
                   ("extrapolated, " if fold.get("extrapolated") else "")
                   + ("pass" if fold.get("pass") else "FAIL"))
        lines.append(f"{fold['temperature_c']:>10.1f} {fold['n_held']:>5} {fold['n_fit']:>6} "
                     f"{f(fold.get('norm_residual_mg_rms')):>8} "
                     f"{f(fold.get('expected_norm_residual_mg_rms')):>7} "
                     f"{f(fold.get('reference_residual_mg_rms')):>7}  {verdict}")
    return "\n".join(lines) + "\n"
