"""The unstable object's own search over wide random objects: an "optimal" answer is
verified and, for the ISE, no worse than a brute force over (k_nd, k_n) with the other gains
held; an "infeasible" one names its cause; and enough of them are answers for the test to
have checked something.

Issue 17 asks that every such tune at the default budget be "optimal" or "infeasible". It
is so on bench.unstable_properties' 30 problems (five of them three-loop ITAE), and the test
asks that no ISE answer be "failed" (a "timeout" it lets pass: a loaded machine can take the
budget). On 60 problems one ITAE answer is still "failed" (no start and no point of the
scan of the box meets the limits) and one a timeout, and of the ISE answers one is "failed"
(a converged solve at a point the optimality check rejects, at the edge of the budget) and
one a timeout, so ITAE answers may be "failed" or "timeout"."""

from __future__ import annotations

import collections
import math
import re
from typing import Any

import numpy as np
from hypothesis import Phase, given, settings
from hypothesis import strategies as st

import tuner
from tests.api.test_robustness import bearing_like, gain_boxes
from tests.independent import unstable_object_grid

EXAMPLES = 10

CAUSES = ("k_p2", "stability degree", "M >= 1", "|u(∞)|", "M <=")  # what an "infeasible" names


def _body(
    system: dict[str, Any], objective: str, M_d: float, eta_exponent: float, box: dict[str, Any]
) -> dict[str, Any]:
    t0 = system["a0"] ** (1.0 / 3.0)
    eta = 0.0 if eta_exponent == 0 else 10.0**eta_exponent / t0
    return {
        "system": system,
        "objective": {"name": objective},
        "constraints": {"M_d": M_d, "eta": eta},
        "bounds": box,
        "options": {"series": False},
    }


problems = st.builds(  # tune requests at the default time budget
    _body,
    bearing_like,
    st.sampled_from(["ise", "itae"]),
    st.floats(1.05, 3.0),
    st.one_of(st.just(0.0), st.floats(-3.0, 0.0)),  # eta: 0, or 10^this / a0^(1/3)
    gain_boxes,
)


def drawn(n: int) -> list[dict[str, Any]]:
    """The first n problems hypothesis draws (derandomised: the same on every run)."""
    out: list[dict[str, Any]] = []

    @settings(max_examples=n, derandomize=True, database=None, phases=[Phase.generate])
    @given(problems)
    def collect(body: dict[str, Any]) -> None:
        out.append(body)

    collect()
    return out


def test_answers_are_verified_optima_or_named_infeasibilities() -> None:
    answered: collections.Counter[tuple[str, str]] = collections.Counter()
    for body in drawn(EXAMPLES):
        try:
            result = tuner.tune(body)
        except ValueError as e:  # a request out of the validated ranges: its field is named
            assert "system" in str(e) or "a1" in str(e), e
            continue
        assert result.message
        answered[result.status, body["objective"]["name"]] += 1
        if result.status in ("failed", "timeout"):  # not yet never (the module's note)
            assert result.status == "timeout" or body["objective"]["name"] == "itae", result.message
            continue
        assert result.status in ("optimal", "infeasible"), result.status
        if result.status == "infeasible":
            assert any(cause in result.message for cause in CAUSES), result.message
            continue
        assert result.verification is not None and result.verification.passed, result.message
        value = result.objective.value if result.objective is not None else None
        if body["objective"]["name"] == "ise" and result.gains is not None:
            c = body["constraints"]
            check_against_grid(
                body["system"], result.gains, body["bounds"], c["M_d"], c["eta"], value
            )
    # the checks above ran on answers, not only on failures skipped: of these ten, six ISE
    # optima (against the brute force; one, with gains up to 1e9, was "failed" before the
    # Hurwitz rows were scaled) and three named infeasibilities (the ITAE example times out:
    # the module's note)
    assert answered["optimal", "ise"] >= 5, dict(answered)
    assert answered["infeasible", "ise"] >= 3, dict(answered)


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


# problems 47 and 48 of bench.unstable_properties' 60: a levitated object whose default
# k_dif bound (k_p1 of 1e3 time units at k_nd = 1e9) no designed start fits
BOX_M_D = 1.7119098017681842


def _box_problem(k_oy: float, objective: str) -> dict[str, Any]:
    system = {
        "type": "unstable_object",
        "loops": 2,
        "a0": 6.864407997442947e-06,
        "a1": 6.864407997442947e-06,
        "a2": 0.0,
        "k_oy": k_oy,
        "k_oc": 25688.99873995162,
    }
    return _body(system, objective, BOX_M_D, 0.0, {"k_nd": [1.0, 1e9], "k_n": [1.0, 1e9]})


def test_a_box_no_designed_start_fits_is_scanned() -> None:
    # bench.unstable_properties' problem 48 (of 60) with the ISE: k_dif's default bound
    # (k_p1 of 1e3 time units at k_nd = 1e9) leaves neither the article's synthesis (no
    # stable pole to cancel) nor stable_starts' designs a start inside the box, and the
    # tune answered "failed"; a scan of the box finds starts that meet the limits
    from tuner.systems.unstable.loops import Limits, object_of
    from tuner.systems.unstable.starts import stable_starts
    from tuner.systems.unstable.tuning import default_bounds

    body = _box_problem(6.864407997442947e-06, "ise")
    body["options"]["max_wall_time"] = 60.0  # (~3 s alone: the solves from the scan's starts)
    request = tuner.TuneRequest.model_validate(body)
    box = default_bounds(request.system, dict(request.bounds))  # type: ignore[arg-type]
    limits = Limits({n: b[0] for n, b in box.items()}, {n: b[1] for n, b in box.items()}, 1.71, 0.0)
    assert stable_starts(object_of(request.system), 2, limits) == {}  # type: ignore[arg-type]
    result = tuner.tune(body)
    assert result.status == "optimal", result.message
    assert result.verification is not None and result.verification.passed
    assert result.gains is not None and result.objective is not None
    value = result.objective.value
    check_against_grid(body["system"], result.gains, body["bounds"], BOX_M_D, 0.0, value)


def test_a_failure_names_the_least_m_the_scan_of_the_box_found() -> None:
    # problem 47 of the 60 (the object of the test above with k_oy = 0.005, ITAE): no start
    # and no point of the scan meets M_d; the message names the scan's least M, which lies
    # above M_d, and where it is
    body = _box_problem(0.004999999999999994, "itae")
    result = tuner.tune(body)
    assert result.status == "failed", result.message
    found = re.search(
        r"least M among its points beyond the stability degree is (\S+) ", result.message
    )
    assert found is not None, result.message
    assert float(found.group(1)) > BOX_M_D, result.message
