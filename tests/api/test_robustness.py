"""Extreme but valid input, over real HTTP: a documented answer, never a 500."""

from __future__ import annotations

import math
from typing import Any

import httpx
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st


def log_uniform(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(math.log10(lo), math.log10(hi)).map(lambda e: 10.0**e)


systems = st.fixed_dictionaries(
    {
        "type": st.just("drive"),
        "tau": log_uniform(1e-4, 10.0),
        "tau_m": log_uniform(1e-3, 100.0),
        "r_over_s": log_uniform(1e-6, 1e6),
        "tau_p": st.sampled_from([0.0, 1e-4, 0.002, 0.05]),
    }
)
constraints = st.fixed_dictionaries({"M_d": st.floats(0.5, 20.0), "eta": st.floats(0.0, 200.0)})


def finite(value: Any) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(finite(v) for v in value.values())
    if isinstance(value, list):
        return all(finite(v) for v in value)
    return True


@settings(
    max_examples=20,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(systems, log_uniform(1e-2, 1e3), constraints)
def test_tune_answers_every_valid_request(
    client: httpx.Client, system: dict[str, Any], omega: float, c: dict[str, float]
) -> None:
    body = {
        "system": system,
        "objective": {"name": "efficiency", "omega": omega},
        "constraints": c,
        "options": {"max_wall_time": 5.0, "series": False},
    }
    r = client.post("/v1/tune", json=body)
    assert r.status_code in (200, 422), r.text
    result = r.json()
    assert finite(result)
    if r.status_code == 200:
        assert result["status"] in ("optimal", "infeasible", "failed", "timeout")
        if result["status"] == "optimal":
            assert result["verification"]["passed"] is True
            m = next(x for x in result["constraints"] if x["name"] == "oscillation index M")
            assert m["value"] <= c["M_d"] * (1 + 1e-3)


@settings(
    max_examples=20,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(systems, st.floats(-1e12, 1e12), st.floats(-1e12, 1e12), log_uniform(1e-2, 1e3))
def test_analyze_answers_every_valid_request(
    client: httpx.Client, system: dict[str, Any], k: float, k1: float, omega: float
) -> None:
    body = {
        "system": system,
        "gains": {"k": k, "k1": k1},
        "objective": {"name": "efficiency", "omega": omega},
        "options": {"series": False},
    }
    r = client.post("/v1/analyze", json=body)
    assert r.status_code in (200, 422), r.text
    assert finite(r.json())


def check_documented(r: httpx.Response) -> None:
    """A verified optimum, "infeasible"/"failed"/"timeout" with a reason, or a 422 that
    names the cause; no NaN or infinity anywhere (JSON has none: they would be null)."""
    assert r.status_code in (200, 422), r.text
    result = r.json()
    assert finite(result)
    if r.status_code == 422:
        assert result["detail"]
        return
    assert result["status"] in ("optimal", "infeasible", "failed", "timeout")
    if result["status"] == "optimal":
        assert result["verification"]["passed"] is True, result["verification"]
        assert result["objective"]["value"] is not None
    else:
        assert result["message"]


bearing_like = st.fixed_dictionaries(  # the bearing's scales, stretched by up to 1e±3
    {
        "type": st.just("unstable_object"),
        "a0": log_uniform(1e-9, 5e-5),
        "a1": st.one_of(st.just(0.0), log_uniform(1e-8, 1e-2)),
        "a2": st.one_of(log_uniform(5e-6, 5.0).map(lambda v: -v), st.just(0.0)),
        "k_oy": log_uniform(1e-9, 5e-3),
        "k_oc": log_uniform(10.0, 1e7),
        "loops": st.sampled_from([2, 3]),
    }
)
gain_boxes = st.sampled_from(
    [(1e-6, 1e-3), (1.0, 1e9), (1e-3, 1e3), (1.0, 30.0), (1.0, 100.0), (0.1, 1e4)]
).map(
    lambda b: {"k_nd": list(b), "k_n": list(b)}  # tiny to huge gains
)


@settings(
    max_examples=12,
    deadline=None,
    derandomize=True,  # the same examples in CI as here
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(bearing_like, st.sampled_from(["ise", "itae"]), st.floats(1.05, 3.0), gain_boxes)
def test_tune_answers_every_valid_unstable_object(
    client: httpx.Client,
    system: dict[str, Any],
    objective: str,
    M_d: float,
    bounds: dict[str, Any],
) -> None:
    body = {
        "system": system,
        "objective": {"name": objective},
        "constraints": {"M_d": M_d},
        "bounds": bounds,
        "options": {"max_wall_time": 3.0, "series": False},
    }
    check_documented(client.post("/v1/tune", json=body))


tracking_like = st.fixed_dictionaries(
    {
        "type": st.just("digital_tracking"),
        "T": log_uniform(1e-4, 1.0),
        "l": st.sampled_from([0, 1, 7, 60, 300, 1000]),
        "T1": st.one_of(st.just(0.0), log_uniform(1e-3, 10.0)),  # stiff to slow lags
        "T2": st.one_of(st.just(0.0), log_uniform(1e-4, 1.0)),
        "feedforward": st.sampled_from(["none", "velocity", "acceleration", "optimised"]),
    }
)
references = st.sampled_from(
    [{"type": "step"}, {"type": "ramp", "rate": 30}, {"type": "parabola", "acceleration": 5}]
)


@settings(
    max_examples=12,
    deadline=None,
    derandomize=True,  # the same examples in CI as here
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(
    tracking_like,
    references,
    st.sampled_from(["ise", "max"]),
    st.floats(1.02, 3.0),
    st.one_of(st.just({}), st.sampled_from([(1e-9, 1e-6), (1e-3, 1e6)])),
)
def test_tune_answers_every_valid_tracking_system(
    client: httpx.Client,
    system: dict[str, Any],
    reference: dict[str, Any],
    measure: str,
    M_d: float,
    K_box: Any,
) -> None:
    body = {
        "system": system,
        "objective": {"name": "tracking_error", "reference": reference, "measure": measure},
        "constraints": {"M_d": M_d},
        "bounds": {"K": list(K_box)} if K_box else {},
        "options": {"max_wall_time": 3.0, "series": False},
    }
    check_documented(client.post("/v1/tune", json=body))
