"""data_synth: realistic simulated accelerometer calibration experiments with known truth.

A VN-100-class MEMS unit is drawn at random (:func:`draw_truth`), placed on a
rig or by hand in the poses of a schedule (:func:`schedule`), turned between
holds with real motion, heated in a thermal chamber with a lagging sensor
temperature, and recorded with white noise, bias random walk, quantization
and optional saturation. :func:`make_scenario` runs a named experiment;
:func:`write_scenario` writes it as a contract HDF5 file with its
``<stem>.truth.json``. See ``docs/synthetic-data.md``.
"""

from __future__ import annotations

from data_synth.options import OPTIONS
from data_synth.output import truth_path, write_long_ramp, write_scenario
from data_synth.scenarios import SCENARIOS, Scenario, make_scenario
from data_synth.schedules import SCHEDULES, schedule
from data_synth.thermal import ChamberProfile
from data_synth.truth import draw_truth

__all__ = [
    "OPTIONS",
    "SCENARIOS",
    "SCHEDULES",
    "ChamberProfile",
    "Scenario",
    "draw_truth",
    "make_scenario",
    "schedule",
    "truth_path",
    "write_long_ramp",
    "write_scenario",
]
