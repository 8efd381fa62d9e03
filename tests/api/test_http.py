"""The API over real HTTP: the contract, and bad input."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import httpx
import pytest

from api.app import app
from tests import independent as ref

DRIVE = {"type": "drive", "tau": 0.05, "tau_m": 0.2, "r_over_s": 1.0}
TUNE = {
    "system": DRIVE,
    "objective": {"name": "efficiency", "omega": 10.0},
    "constraints": {"M_d": 1.3, "eta": 1.0},
}


def test_health(client: httpx.Client) -> None:
    r = client.get("/v1/health")
    assert r.status_code == 200
    assert r.json()["status"] == "ok" and r.json()["version"]


def test_tune(client: httpx.Client) -> None:
    r = client.post("/v1/tune", json=TUNE)
    assert r.status_code == 200
    body = r.json()
    assert body["status"] == "optimal" and body["success"] is True
    k, k1 = body["gains"]["k"], body["gains"]["k1"]
    assert ref.degree(0.05, 0.2, 0, k, k1) > 1.0
    assert ref.dense_M(0.05, 0.2, 0, k, k1) <= 1.3 * 1.001
    assert abs(body["objective"]["value"] - ref.efficiency_eq15(0.05, 0.2, k, k1, 10.0)) < 1e-9
    assert body["verification"]["passed"] is True
    assert {c["name"] for c in body["constraints"]} >= {"stability degree", "oscillation index M"}


def test_analyze_stable_and_unstable(client: httpx.Client) -> None:
    base = {"system": DRIVE, "objective": {"name": "efficiency", "omega": 10.0}}
    r = client.post("/v1/analyze", json=base | {"gains": {"k": 50.0, "k1": 3.0}})
    assert r.status_code == 200
    body = r.json()
    assert body["stable"] is True
    assert abs(body["stability_degree"] - ref.degree(0.05, 0.2, 0, 50, 3)) < 1e-9
    assert abs(body["M"] - ref.dense_M(0.05, 0.2, 0, 50, 3)) < 1e-4 * body["M"]
    assert body["verification"]["passed"] is True
    # tau*alpha > 1 + beta: unstable, reported as such (M is undefined: null)
    r = client.post("/v1/analyze", json=base | {"gains": {"k": 1000.0, "k1": 0.0}})
    assert r.status_code == 200
    assert r.json()["stable"] is False and r.json()["M"] is None


def test_stability_region_is_the_article_line(client: httpx.Client) -> None:
    r = client.post(
        "/v1/stability-region", json={"system": DRIVE | {"r_over_s": 2.0}, "points": 50}
    )
    assert r.status_code == 200
    region = r.json()["regions"][0]
    assert region["eta"] == 0.0 and not region["bounded"]
    curves = {c["kind"]: c for c in region["curves"]}
    # tau*alpha = 1 + beta, i.e. k1 = tau*k - s/r; and the real boundary k = 0
    for k, k1 in zip(curves["complex"]["k"], curves["complex"]["k1"], strict=True):
        assert abs(0.05 * 2.0 * k - (1 + 2.0 * k1)) <= 1e-9 * (1 + abs(k))
    assert max(abs(k) for k in curves["real"]["k"]) < 1e-12


def test_impossible_problem_is_a_200_infeasible(client: httpx.Client) -> None:
    r = client.post("/v1/tune", json=TUNE | {"constraints": {"M_d": 0.95}})
    assert r.status_code == 200
    assert r.json()["status"] == "infeasible" and "M_d" in r.json()["message"]


BAD: list[tuple[str, dict[str, Any], str]] = [
    ("negative time constant", TUNE | {"system": DRIVE | {"tau": -0.1}}, "body.system.tau"),
    ("zero gain r/s", TUNE | {"system": DRIVE | {"r_over_s": 0}}, "body.system.r_over_s"),
    (
        "empty band",
        TUNE | {"objective": {"name": "efficiency_band", "omega_lo": 5, "omega_hi": 1}},
        "body.objective",
    ),
    ("empty bounds", TUNE | {"bounds": {"k": [5, 1]}}, "body"),
    ("unknown gain", TUNE | {"bounds": {"kp": [0, 1]}}, "body"),
    ("unknown field", TUNE | {"colour": "red"}, "body.colour"),
    ("unknown system", TUNE | {"system": {"type": "boiler"}}, "body.system"),
    ("negative eta", TUNE | {"constraints": {"eta": -1}}, "body.constraints.eta"),
    ("missing objective", {"system": DRIVE}, "body.objective"),
    ("half a program", TUNE | {"system": DRIVE | {"a": 0.1}}, "body.system"),
    ("too many starts", TUNE | {"options": {"starts": 1000}}, "body.options.starts"),
    ("analyze without k1", {"system": DRIVE, "gains": {"k": 1.0}}, "body"),
]


@pytest.mark.parametrize(("why", "body", "path"), BAD, ids=[b[0] for b in BAD])
def test_bad_input_is_a_422_naming_the_field(
    client: httpx.Client, why: str, body: dict[str, Any], path: str
) -> None:
    endpoint = "/v1/analyze" if "gains" in body else "/v1/tune"
    r = client.post(endpoint, json=body)
    assert r.status_code == 422, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    problem = r.json()
    assert problem["status"] == 422 and problem["errors"]
    assert any(e["path"].startswith(path) for e in problem["errors"]), problem


@pytest.mark.parametrize(
    "raw",
    [
        '{"system": {"type": "drive", "tau": NaN, "tau_m": 0.2, "r_over_s": 1}, '
        '"objective": {"name": "efficiency", "omega": 1}}',
        "{not json",
        "[]",
        "",
    ],
)
def test_non_numbers_and_broken_json(client: httpx.Client, raw: str) -> None:
    r = client.post("/v1/tune", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == 422
    assert r.headers["content-type"].startswith("application/problem+json")


def test_oversized_body_is_413(client: httpx.Client) -> None:
    r = client.post(
        "/v1/tune",
        content=b"{" + b" " * 2_000_000 + b"}",
        headers={"content-type": "application/json"},
    )
    assert r.status_code == 413
    assert r.json()["status"] == 413


def test_committed_openapi_matches_the_app() -> None:
    committed = json.loads((Path(__file__).parents[2] / "openapi.json").read_text(encoding="utf-8"))
    assert committed == json.loads(json.dumps(app.openapi())), (
        "regenerate: tuner openapi --out openapi.json"
    )
