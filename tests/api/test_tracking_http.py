"""The digital tracking system over real HTTP: the issue's analyze request, tuning per
feed-forward option, and bad input."""

from __future__ import annotations

from typing import Any

import httpx
import pytest

from tests.examples import RAMP_ERROR, TRACKING


def test_analyze_the_design_example(client: httpx.Client) -> None:
    body = {
        "system": TRACKING | {"feedforward": "velocity"},
        "gains": {"K": 0.2895},
        "constraints": {"sigma_d": 0.2},
        "references": [
            {"type": "step"},
            {"type": "ramp", "rate": 30},
            {"type": "parabola", "acceleration": 30},
        ],
        "tolerance": 0.5,
    }
    r = client.post("/v1/analyze", json=body)
    assert r.status_code == 200, r.text
    result = r.json()
    tracking = result["tracking"]
    assert abs(tracking["K_cr"] - 2.210) < 0.01 * 2.210
    assert abs(tracking["paper"]["M_d"] - 1.211) < 1e-3
    step, ramp, parabola = tracking["responses"]
    assert abs(step["overshoot_pct"] - 21) <= 0.5 and abs(ramp["max_error"] - 21.805) < 0.2
    assert parabola["below_tolerance_after"] is None  # velocity compensation leaves an error
    assert len(step["series"]["t"]) > 100
    assert result["verification"]["passed"] is True


@pytest.mark.parametrize(
    ("feedforward", "status"),
    [("none", "optimal"), ("velocity", "optimal"), ("acceleration", "infeasible")],
)
def test_tune_each_filter(client: httpx.Client, feedforward: str, status: str) -> None:
    body = {
        "system": TRACKING | {"feedforward": feedforward},
        "objective": RAMP_ERROR,
        "constraints": {"sigma_d": 0.2},
        "options": {"series": False},
    }
    r = client.post("/v1/tune", json=body)
    assert r.status_code == 200, r.text
    result = r.json()
    assert result["status"] == status, result["message"]
    if status == "optimal":
        assert result["verification"]["passed"] is True
        M = next(c for c in result["constraints"] if c["name"] == "oscillation index M")
        assert M["satisfied"]
    else:
        assert "> M_d" in result["message"]


BAD: list[tuple[str, str, dict[str, Any]]] = [
    (
        "delay above the limit",
        "/v1/analyze",
        {"system": TRACKING | {"l": 5000}, "gains": {"K": 0.1}},
    ),
    ("negative delay", "/v1/analyze", {"system": TRACKING | {"l": -1}, "gains": {"K": 0.1}}),
    ("negative T1", "/v1/analyze", {"system": TRACKING | {"T1": -0.1}, "gains": {"K": 0.1}}),
    ("NaN period", "/v1/analyze", {"system": TRACKING | {"T": "NaN"}, "gains": {"K": 0.1}}),
    (
        "two forms of the plant",
        "/v1/analyze",
        {"system": TRACKING | {"Q": [0.002, 0.12, 1.0]}, "gains": {"K": 0.1}},
    ),
    (
        "Q(0) not 1",
        "/v1/analyze",
        {
            "system": {"type": "digital_tracking", "T": 0.02, "l": 3, "Q": [1.0, 2.0]},
            "gains": {"K": 0.1},
        },
    ),
    (
        "unstable Q",
        "/v1/analyze",
        {
            "system": {"type": "digital_tracking", "T": 0.02, "l": 3, "Q": [-0.1, 1.0]},
            "gains": {"K": 0.1},
        },
    ),
    ("c1 for a fixed filter", "/v1/analyze", {"system": TRACKING, "gains": {"K": 0.1, "c1": 1}}),
    (
        "horizon too long",
        "/v1/analyze",
        {"system": TRACKING, "gains": {"K": 0.1}, "horizon": 1e6},
    ),
    (
        "M_d and sigma_d",
        "/v1/analyze",
        {"system": TRACKING, "gains": {"K": 0.1}, "constraints": {"M_d": 1.3, "sigma_d": 0.2}},
    ),
    ("eta", "/v1/analyze", {"system": TRACKING, "gains": {"K": 0.1}, "constraints": {"eta": 1}}),
    (
        "a ramp with a height",
        "/v1/analyze",
        {"system": TRACKING, "gains": {"K": 0.1}, "references": [{"type": "ramp", "height": 1}]},
    ),
    (
        "references for the drive",
        "/v1/analyze",
        {
            "system": {"type": "drive", "tau": 0.05, "tau_m": 0.2, "r_over_s": 1.0},
            "gains": {"k": 1.0, "k1": 0.1},
            "references": [{"type": "step"}],
        },
    ),
    (
        "sigma_d for the drive",
        "/v1/tune",
        {
            "system": {"type": "drive", "tau": 0.05, "tau_m": 0.2, "r_over_s": 1.0},
            "objective": {"name": "efficiency", "omega": 1.0},
            "constraints": {"sigma_d": 0.2},
        },
    ),
    (
        "ise objective for the tracking system",
        "/v1/tune",
        {"system": TRACKING, "objective": {"name": "ise"}},
    ),
    (
        "negative K bound",
        "/v1/tune",
        {
            "system": TRACKING,
            "objective": {"name": "tracking_error", "reference": {"type": "step"}},
            "bounds": {"K": [-1, 1]},
        },
    ),
    ("stability region", "/v1/stability-region", {"system": TRACKING}),
]


@pytest.mark.parametrize(("why", "path", "body"), BAD, ids=[b[0] for b in BAD])
def test_bad_input(client: httpx.Client, why: str, path: str, body: dict[str, Any]) -> None:
    r = client.post(path, json=body)
    assert r.status_code == 422, r.text
    assert r.json()["errors"]
