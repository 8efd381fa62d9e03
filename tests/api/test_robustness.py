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
