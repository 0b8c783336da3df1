"""Shared pieces of the PX4 exports: device ids, slots, the ``.params`` layout."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.core.firmware import px4 as fw
from calibfit.outputs.export import _common as c

__all__ = ["INT32", "REAL32", "UNKNOWN_DEVICE", "DeviceId", "device_id", "instance", "text_of"]

INT32, REAL32 = 6, 9
#: A device id standing for "this sensor" when its id is unknown: no parameter holds it.
UNKNOWN_DEVICE: Final = 0x7FFFFFFE


@dataclass(frozen=True)
class DeviceId:
    """The sensor's device id, both forms, and where it came from."""

    signed: int
    unsigned: int
    source: str


def device_id(cal: Calibration, opts: c.ExportOptions) -> DeviceId | None:
    """``--device-id``, else the coefficient file's ``fit.device_id``, validated; or None.

    Raises
    ------
    CalibfitError
        Not a valid PX4 device id (0, beyond 32 bits); the message names
        ``--device-id`` or ``fit.device_id``.
    """
    if opts.device_id is not None:
        signed = fw.device_id_param(int(opts.device_id))
        return DeviceId(signed, fw.device_id_unsigned(signed), "--device-id")
    raw = cal.fit.get("device_id")
    if raw is None:
        return None
    try:
        if isinstance(raw, str):
            value = int(raw.strip(), 0)  # decimal, or 0x… as PX4 prints ids in hex
        else:
            value = int(raw) if not isinstance(raw, float) or raw.is_integer() else None
    except (TypeError, ValueError):
        value = None
    if value is None or isinstance(raw, bool):
        raise CalibfitError(f"must be an integer device id, got {raw!r}", field="fit.device_id")
    try:
        signed = fw.device_id_param(value)
    except CalibfitError as err:
        raise CalibfitError(str(err).replace("--device-id", "fit.device_id"),
                            field="fit.device_id") from None
    return DeviceId(signed, fw.device_id_unsigned(signed), "fit.device_id")


def instance(opts: c.ExportOptions, prefix: str) -> int:
    """The slot ``n`` (0–3, default 0)."""
    n = 0 if opts.instance is None else int(opts.instance)
    if not 0 <= n < fw.SLOTS:
        raise CalibfitError(
            f"--instance must be 0 to 3 for px4 ({prefix}0 … {prefix}3), got {n}")
    return n


def text_of(cal: Calibration, title: str, lines: list[str],
            rows: list[tuple[str, str, int]]) -> str:
    """The whole ``.params`` text: header comments, then one line per parameter."""
    head = c.comment_block(cal, title, lines)
    body = "".join(f"1\t1\t{name}\t{val}\t{typ}\n" for name, val, typ in rows)
    return "# Onboard parameters for Vehicle 1\n#\n" + head \
        + "#\n# Vehicle-Id Component-Id Name Value Type\n" + body
