"""Seed 003 over wide random but well-posed tracking systems: every tune is "optimal"
(verified, the constraint met) or "infeasible" with its cause, never "failed" or "timeout";
where the horizon is short enough, no K of an independent dense scan beats the tuned design.

The tunes get a 60 s budget: the test is about the answers, not the speed (which is bench/'s:
at the default 10 s the optimised feed-forward can still run out of time — issue 17 is open on
it; one of these examples, l = 1 and T = 1.9e-4 s over 100 000 periods, takes ~60 s on a
shared machine, ~25 s of search (its M is held at a resonance 2.4e-8 wide) and the rest the
verification's simulations, which step a block of l periods at a time)."""

from __future__ import annotations

import math
from typing import Any

import pytest
from hypothesis import HealthCheck, Phase, given, note, settings
from hypothesis import strategies as st

from tests.api.test_robustness import tracking_like
from tests.independent import tracking_brute_force
from tuner.models import TuneRequest
from tuner.systems.tracking.models import DigitalTrackingSystem
from tuner.systems.tracking.tuning import default_horizon
from tuner.tuning import tune

systems = tracking_like  # the robustness test's ranges

# (reference, measure): the largest error of a step is the step itself (a 422)
objectives = st.sampled_from(
    [
        ({"type": "step"}, "ise"),
        ({"type": "ramp", "rate": 30}, "ise"),
        ({"type": "ramp", "rate": 30}, "max"),
        ({"type": "parabola", "acceleration": 5}, "ise"),
        ({"type": "parabola", "acceleration": 5}, "max"),
    ]
)
BUDGET = 60.0  # s per tune (see the module's note)
BRUTE_FORCE_PERIODS = 3000  # the horizons the independent scan simulates (a sample)
BRUTE_FORCE_RTOL = 1e-4  # the scan's M on a grid can miss a peak by a hair


def articles_filters(system: dict[str, Any]) -> dict[str, Any]:
    """(c1, c2) of K for the filters the tuned one must do at least as well as: its own, or
    for "optimised" every filter of the article (each is one of its (c1, c2))."""
    T, tau, q1 = system["T"], system["l"] * system["T"], system["T1"] + system["T2"]
    table = {
        "none": lambda K: (0.0, 0.0),
        "velocity": lambda K: (1.0 / (K * T), 0.0),
        "acceleration": lambda K: (1.0 / (K * T), (tau + T + q1) / (K * T**2)),
    }
    kind = system["feedforward"]
    return table if kind == "optimised" else {kind: table[kind]}


# a pole of a real root below zero is ln|z|/T + jπ/T: a NaN from a real logarithm would pass
# unnoticed into the optimality check's pole pieces (it did, on one of these systems)
@pytest.mark.filterwarnings("error:invalid value encountered in log:RuntimeWarning")
@settings(
    max_examples=24,
    deadline=None,
    derandomize=True,
    phases=[Phase.explicit, Phase.generate],  # a tune is seconds: no shrinking
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    systems,
    objectives,
    st.floats(1.05, 3.0),
    st.one_of(st.just(None), st.sampled_from([(1e-9, 1e-6), (1e-3, 1e6)])),
)
def test_every_tracking_system_tunes_to_a_verified_optimum_or_a_proven_infeasibility(
    system: dict[str, Any],
    objective: tuple[dict[str, Any], str],
    M_d: float,
    K_box: tuple[float, float] | None,
) -> None:
    reference, measure = objective
    body = {
        "system": system,
        "objective": {"name": "tracking_error", "reference": reference, "measure": measure},
        "constraints": {"M_d": M_d},
        "bounds": {"K": list(K_box)} if K_box else {},
        "options": {"series": False, "max_wall_time": BUDGET},
    }
    note(repr(body))
    request = TuneRequest.model_validate(body)
    r = tune(request)
    assert r.status in ("optimal", "infeasible"), (r.status, r.message)
    assert r.message
    assert isinstance(request.system, DigitalTrackingSystem)
    horizon = default_horizon(request.system)
    if r.status == "optimal":
        assert r.verification is not None and r.verification.passed, r.verification
        assert r.verification.M is not None and r.verification.M <= M_d * (1 + 1e-6)
        assert r.objective is not None and r.objective.value is not None
        assert math.isfinite(r.objective.value)
    if horizon / system["T"] > BRUTE_FORCE_PERIODS or system["l"] > 60:
        return
    kind = reference["type"]
    size = float(reference.get("rate", reference.get("acceleration", 1.0)))
    best, _ = tracking_brute_force(
        system["T1"],
        system["T2"],
        system["T"],
        system["l"],
        articles_filters(system),
        kind,
        size,
        measure,
        horizon,
        M_d,
        K_box,
    )
    if r.status == "infeasible":
        assert not math.isfinite(best), (best, r.message)  # no K of the scan qualifies either
    else:
        assert r.objective is not None and r.objective.value is not None
        assert best >= r.objective.value * (1 - BRUTE_FORCE_RTOL), (best, r.objective.value)
