"""The IMU scenarios of ``calibfit synth``: one unit's gyroscope on a rate table, or its tumble.

``calibfit synth --scenario imu-rate-table -o rt.h5`` writes ``rt.h5`` (the
gyroscope's ``gyro``, ``pose``, ``rate_reference``) and
``calibfit synth --scenario imu-tumble -o tb.h5`` writes ``tb.h5`` (``raw``,
``gyro``, ``mag`` of a static tumble); both write the three truths of the unit,
``OUT.accelerometer.truth.json``, ``OUT.gyroscope.truth.json`` and
``OUT.magnetometer.truth.json``, and ``OUT.truth.json`` (the scenario's own
sensor: the gyroscope for the rate table, the accelerometer for the tumble).
The same ``--unit-seed`` is the same unit in both. Options (``--set NAME=VALUE``)
are the keyword arguments of :func:`data_synth.imu.rate_table`,
:func:`data_synth.imu.static_tumble` and :func:`data_synth.motions.hand_tumble_imu`
(``hand-tumble-imu``: its ``OUT.truth.json`` is the gyroscope's), and ``thermal`` (a unit with
temperature coefficients, :func:`data_synth.imu.draw_imu`).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from data_synth.imu import ImuTruth, Recorded, draw_imu, rate_table, static_tumble
from data_synth.motions import hand_tumble_imu

__all__ = ["IMU_SCENARIOS", "ImuScenario", "make_imu_scenario"]


@dataclass(frozen=True)
class ImuScenario:
    """An IMU experiment: what it records, and which sensor its ``OUT.truth.json`` is."""

    description: str
    primary: str
    build: Callable[..., Recorded]


#: The IMU scenarios by name.
IMU_SCENARIOS: dict[str, ImuScenario] = {
    "imu-rate-table": ImuScenario(
        "gyroscope on a single-axis rate table: each axis up and down, ±30/90/180 °/s and "
        "at rest, Earth's rate in rate_reference (gyro, pose, rate_reference)",
        "gyroscope", rate_table),
    "imu-tumble": ImuScenario(
        "static tumble of a whole IMU, 24 holds, moves between them (raw, gyro, mag; "
        "field_ut, --set disturbed=1 for a hold near steel)", "accelerometer", static_tumble),
    "hand-tumble-imu": ImuScenario(
        "hand tumble of a whole IMU, 18 holds, hand motions between them (1-3 s, up to a few "
        "hundred °/s, coning; raw, gyro, mag; Earth's rate at latitude 48°; --set "
        "bias_instability_deg_h=5 for a wandering bias, slip_holds=[8] for a hold that slips)",
        "gyroscope", hand_tumble_imu),
}


def make_imu_scenario(name: str, *, seed: int, unit_seed: int | None = None,
                      options: Mapping[str, Any] | None = None
                      ) -> tuple[Recorded, ImuTruth, str]:
    """Simulate one IMU scenario.

    Parameters
    ----------
    name : str
        A key of :data:`IMU_SCENARIOS`.
    seed, unit_seed : int
        Procedure and noise; the unit (default ``seed``).
    options : mapping, optional
        Keyword arguments of the scenario's function, and ``thermal``.

    Returns
    -------
    recorded : Recorded
    truth : ImuTruth
    primary : str
        The sensor type of ``OUT.truth.json``.

    Raises
    ------
    ValueError
        An option the scenario does not have, or a bad value.
    """
    scen = IMU_SCENARIOS[name]
    opts = dict(options or {})
    thermal = bool(opts.pop("thermal", False))
    known = set(inspect.signature(scen.build).parameters) - {"truth", "seed"}
    unknown = sorted(set(opts) - known)
    if unknown:
        raise ValueError(f"scenario {name!r} has no option {unknown[0]!r}; it has "
                         f"{', '.join(sorted(known | {'thermal'}))}")
    truth = draw_imu(seed if unit_seed is None else unit_seed, thermal=thermal)
    try:
        rec = scen.build(truth, seed, **opts)
    except TypeError as exc:
        raise ValueError(f"scenario {name!r}: {exc}") from None
    return rec, truth, scen.primary
