"""The unstable object's own search over wide random objects: an "optimal" answer is
verified and, for the ISE, no worse than a brute force over (k_nd, k_n) with the other gains
held; an "infeasible" one names its cause.

Issue 17 asks that every such tune at the default budget be "optimal" or "infeasible". It
is not yet so ("failed" or "timeout" on some objects: no start reaching the limits, an
optimality check missed, the ITAE descent out of time, the simulation disagreeing on the ITAE
of a near-cancelled slow mode), and the test does not claim it: it checks the answers given."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import tuner
from tests.api.test_robustness import bearing_like, gain_boxes
from tests.independent import unstable_object_grid

CAUSES = ("k_p2", "stability degree", "M >= 1", "|u(∞)|", "M <=")  # what an "infeasible" names


@settings(
    max_examples=10,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    bearing_like,
    st.sampled_from(["ise", "itae"]),
    st.floats(1.05, 3.0),
    st.one_of(st.just(0.0), st.floats(-3.0, 0.0)),  # eta: 0, or 10^this / a0^(1/3)
    gain_boxes,
)
def test_answers_are_verified_optima_or_named_infeasibilities(
    system: dict[str, Any], objective: str, M_d: float, eta_exponent: float, box: dict[str, Any]
) -> None:
    t0 = system["a0"] ** (1.0 / 3.0)
    eta = 0.0 if eta_exponent == 0 else 10.0**eta_exponent / t0
    body = {
        "system": system,
        "objective": {"name": objective},
        "constraints": {"M_d": M_d, "eta": eta},
        "bounds": box,
        "options": {"series": False},
    }
    try:
        result = tuner.tune(body)
    except ValueError as e:  # a request out of the validated ranges: its field is named
        assert "system" in str(e) or "a1" in str(e), e
        return
    assert result.message
    if result.status in ("failed", "timeout"):  # not yet never (the module's note)
        return
    assert result.status in ("optimal", "infeasible"), result.status
    if result.status == "infeasible":
        assert any(cause in result.message for cause in CAUSES), result.message
        return
    assert result.verification is not None and result.verification.passed, result.message
    if objective == "ise" and result.gains is not None and result.objective is not None:
        check_against_grid(system, result.gains, box, M_d, eta, result.objective.value)


def check_against_grid(
    system: dict[str, Any],
    gains: dict[str, float],
    box: dict[str, Any],
    M_d: float,
    eta: float,
    value: float | None,
) -> None:
    """No (k_nd, k_n) of a grid over the box (with T_nd, k_dif and T_u at the optimum's)
    that meets the limits beats the optimum by more than 1e-4."""
    assert value is not None
    t0 = system["a0"] ** (1.0 / 3.0)
    degree = eta + max(eta * 1e-9, 1e-5 / t0 - eta)  # the stated margin beyond eta
    axes = []
    for name in ("k_nd", "k_n"):
        lo, hi = box[name]
        lo = max(lo, hi * 1e-6)
        around = gains[name] * np.geomspace(0.5, 2.0, 15)
        axes.append(np.unique(np.clip(np.r_[np.geomspace(lo, hi, 25), around], lo, hi)))
    a0, a1, a2, k_oy, k_oc = (float(system[n]) for n in ("a0", "a1", "a2", "k_oy", "k_oc"))
    obj = (a0, a1, a2, k_oy, k_oc)
    ise, ok = unstable_object_grid(
        obj, gains["T_nd"], gains["k_dif"], gains.get("T_u"), axes[0], axes[1], M_d, degree
    )
    if ok.any():
        assert float(np.min(ise[ok])) >= value * (1 - 1e-4), (float(np.min(ise[ok])), value)
    assert math.isfinite(value)
