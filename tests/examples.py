"""The articles' example systems, shared by the tests and the benchmarks."""

from __future__ import annotations

from typing import Any

# seed 001: the magnetic bearing (without the number of loops)
BEARING: dict[str, Any] = {
    "type": "unstable_object",
    "a0": 5e-8,
    "a1": 1e-5,
    "a2": -0.005,
    "k_oy": 5e-6,
    "k_oc": 1e4,
}

# seed 003: the tracking system of the article's table (without the feed-forward)
TRACKING: dict[str, Any] = {"type": "digital_tracking", "T1": 0.1, "T2": 0.02, "T": 0.02, "l": 30}

# seed 003: the tracking error for the article's ramp of 30 deg/s, worst over the horizon
RAMP_ERROR: dict[str, Any] = {
    "name": "tracking_error",
    "reference": {"type": "ramp", "rate": 30},
    "measure": "max",
}

# a small drive problem for the service's tests: the job, crash and load tests
SMALL_DRIVE: dict[str, Any] = {
    "system": {"type": "drive", "tau": 0.05, "tau_m": 0.2, "r_over_s": 1.0},
    "objective": {"name": "efficiency", "omega": 5.0},
    "options": {"series": False},
}
