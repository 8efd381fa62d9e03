"""Well-posed requests that a family's own solver left short of a verified optimum (issue
17's cases) answered "optimal" all the same: solved again from the family's admissible gains
on its formulas (tuner.scenarios.rescued) and verified; the optimum against a brute force."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import tuner
from tests.examples import loop_request
from tests.independent import drive_scenarios_grid
from tuner.scenarios import rescued
from tuner.systems import family_of

DRIVE: dict[str, Any] = {  # a slow real pole on the eta = 0 margin: k -> 0
    "system": {
        "type": "drive",
        **{"tau": 0.07112633797192286, "tau_m": 0.4415398260473765, "r_over_s": 1.0},
    },
    "objective": {"name": "efficiency", "omega": 6.091733452896346},
    "constraints": {"M_d": 1.4686344718242377, "eta": 0},
    "bounds": {"k": [0, 400], "k1": [0, 60]},
    "options": {"series": False, "max_wall_time": 30},  # the default 10 s is enough unloaded
}
BEARING: dict[str, Any] = {
    "system": {
        "type": "unstable_object",
        **{"a0": 5e-8, "a1": 1e-5, "a2": -0.005, "k_oy": 5e-6, "k_oc": 1e4, "loops": 3},
    },
    "objective": {"name": "ise"},
    "constraints": {"M_d": 1.2, "eta": 0},
    "bounds": {"k_nd": [0, 32], "k_n": [0, 32]},
    "options": {"series": False, "max_wall_time": 60},
}


def _optimal(result: tuner.TuneResult) -> None:
    assert result.status == "optimal", result.message
    assert result.verification is not None and result.verification.passed
    assert result.verification.optimality is not None and result.verification.optimality.passed


def test_the_drive_on_its_eta_margin_is_optimal_as_a_brute_force_says() -> None:
    result = tuner.tune(DRIVE)
    _optimal(result)
    assert result.gains is not None and result.objective and result.objective.value
    system, c = DRIVE["system"], DRIVE["constraints"]
    k, k1 = result.gains["k"], result.gains["k1"]  # r/s = 1: alpha = k, beta = k1
    margin = 1e-5 / system["tau"]  # eta = 0 keeps the poles 1e-5/τ off the axis
    for alphas, betas in (
        (np.linspace(0.0, 40.0, 201)[1:], np.linspace(0.0, 60.0, 201)),  # the whole box
        (k * np.linspace(0.9, 3.0, 101), k1 * np.linspace(0.9, 1.1, 101)),  # around it
    ):
        kes, ok = drive_scenarios_grid(
            system["tau"],
            [system["tau_m"]],
            DRIVE["objective"]["omega"],
            c["M_d"],
            margin,
            alphas,
            betas,
        )
        assert float(np.min(kes[0][ok])) >= result.objective.value * (1 - 1e-6)
    assert result.objective.value == pytest.approx(0.2501, abs=1e-4)  # the brute force


def test_the_three_loop_bearing_at_eta_0_is_optimal() -> None:
    result = tuner.tune(BEARING)
    _optimal(result)
    assert result.paper is not None  # the article's design stays beside the optimum
    assert result.objective and result.objective.value is not None
    assert result.paper.objective.value is not None
    assert result.objective.value < result.paper.objective.value


@pytest.mark.parametrize("left", [0.0, 1e-9])
def test_a_failed_result_whose_rescue_the_budget_cuts_is_a_timeout(left: float) -> None:
    """A family's "failed" answer with admissible gains, and no time left to solve again
    from them: "timeout" (more time might have certified it), its gains kept; with 30 s
    the same result is solved again and verified."""
    plant = {"num": [1.0], "den": [1.0, 1.0], "delay": 1.0}
    request = tuner.TuneRequest.model_validate(loop_request(plant, {"form": "pi"}, 1.4))
    family = family_of(request.system)
    tuned = family.tune(request)
    failed = tuned.model_copy(update={"status": "failed", "message": "its check failed"})
    result = rescued(family, request, failed, left)
    assert result.status == "timeout", result.message
    assert result.gains == tuned.gains
    assert "the time budget ran out" in result.message and "its check failed" in result.message
    assert rescued(family, request, failed, 30.0).status == "optimal"
