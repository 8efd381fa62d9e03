"""The conformance suite: every registered family, through its own example request, does
what the service promises of any family (in the spirit of scikit-learn's
``parametrize_with_checks``). A new family gets these tests by registering."""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jsonschema_rs
import pytest
from fastapi.testclient import TestClient

import tuner
from api.app import create_app
from tuner.family import Family
from tuner.systems import FAMILIES

OPENAPI = json.loads((Path(__file__).parents[1] / "openapi.json").read_text(encoding="utf-8"))
families = pytest.mark.parametrize("family", list(FAMILIES.values()), ids=list(FAMILIES))


def schema(name: str) -> Any:
    """A validator of the committed openapi.json's component ``name``."""
    return jsonschema_rs.validator_for(
        {"$ref": f"#/components/schemas/{name}", "components": OPENAPI["components"]}
    )


@pytest.fixture(scope="module")
def tuned() -> dict[str, tuner.TuneResult]:
    """Each family's example, tuned once for the checks below."""
    return {
        f.type: tuner.tune(tuner.TuneRequest.model_validate(f.example())) for f in FAMILIES.values()
    }


@pytest.fixture(scope="module")
def http(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    with TestClient(create_app(tmp_path_factory.mktemp("store"), workers=0)) as client:
        yield client


@families
def test_the_example_tunes_to_a_verified_optimum(
    family: Family, tuned: dict[str, tuner.TuneResult]
) -> None:
    result = tuned[family.type]
    assert result.status == "optimal" and result.success, result.message
    v = result.verification
    assert v is not None and v.passed
    assert v.optimality is not None and v.optimality.passed, v.optimality
    assert any(c.name == "optimality" and c.passed for c in v.checks)
    system = family.system.model_validate(family.example()["system"])
    assert result.gains is not None and set(result.gains) == set(family.gains(system))


@families
def test_analyze_at_the_tuned_gains_agrees(
    family: Family, tuned: dict[str, tuner.TuneResult]
) -> None:
    result = tuned[family.type]
    assert result.gains is not None and result.objective is not None
    body = family.example()
    request = {
        "system": body["system"],
        "gains": result.gains,
        "objective": body["objective"],
        "constraints": body.get("constraints", {}),
        "options": {"series": False},
    }
    analysis = tuner.analyze(tuner.AnalyzeRequest.model_validate(request))
    assert analysis.objective is not None and analysis.objective.value is not None
    assert math.isclose(analysis.objective.value, result.objective.value, rel_tol=1e-9)
    tuned_values = {c.name: c.value for c in result.constraints if "bound" not in c.name}
    analysed = {c.name: c.value for c in analysis.constraints}
    for name, value in tuned_values.items():
        assert name in analysed
        assert value is not None and analysed[name] is not None
        assert math.isclose(analysed[name], value, rel_tol=1e-9), name


@families
def test_request_and_result_survive_json_and_fit_openapi(
    family: Family, tuned: dict[str, tuner.TuneResult]
) -> None:
    body = family.example()
    request = tuner.TuneRequest.model_validate(body)
    assert tuner.TuneRequest.model_validate_json(request.model_dump_json()) == request
    schema("TuneRequest").validate(json.loads(request.model_dump_json()))
    result = tuned[family.type]
    again = tuner.TuneResult.model_validate_json(result.model_dump_json())
    assert again == result
    schema("TuneResult").validate(json.loads(result.model_dump_json()))


@families
def test_an_unknown_gain_and_an_empty_range_are_422(family: Family, http: TestClient) -> None:
    body = family.example()
    unknown = copy.deepcopy(body)
    unknown.setdefault("bounds", {})["no_such_gain"] = [0.0, 1.0]
    r = http.post("/v1/tune", json=unknown)
    assert r.status_code == 422 and "no_such_gain" in r.text
    gain = family.gains(family.system.model_validate(body["system"]))[0]
    empty = copy.deepcopy(body)
    empty.setdefault("bounds", {})[gain] = [2.0, 1.0]
    r = http.post("/v1/tune", json=empty)
    assert r.status_code == 422 and "empty" in r.text


@families
def test_a_spent_time_budget_is_timeout(family: Family) -> None:
    body = family.example() | {"options": {"max_wall_time": 1e-9, "series": False}}
    result = tuner.tune(tuner.TuneRequest.model_validate(body))
    assert result.status == "timeout" and not result.success, result.message
    robust = tuner.tune(tuner.TuneRequest.model_validate(body | {"scenarios": [body["system"]]}))
    assert robust.status == "timeout" and not robust.success, robust.message


@families
def test_a_scenario_equal_to_the_system_changes_nothing(
    family: Family, tuned: dict[str, tuner.TuneResult]
) -> None:
    """The robust solve on the family's evaluator: the example with its system twice is the
    example's optimum, verified on both, its shadow prices the same (shared between the
    copies)."""
    body = family.example() | {"options": {"series": False, "max_wall_time": 60.0}}
    robust = tuner.tune(tuner.TuneRequest.model_validate(body | {"scenarios": [body["system"]]}))
    single = tuned[family.type]
    assert robust.status == "optimal", robust.message
    assert robust.verification is not None and robust.verification.passed
    assert [s.verification.passed for s in robust.scenarios if s.verification] == [True, True]
    assert robust.gains is not None and single.gains is not None
    for name, value in single.gains.items():
        assert math.isclose(robust.gains[name], value, rel_tol=1e-4, abs_tol=1e-9), name
    assert robust.objective is not None and single.objective is not None
    assert single.objective.value is not None
    assert math.isclose(robust.objective.value or 0.0, single.objective.value, rel_tol=1e-6)
    prices = {c.name: c.shadow_price for c in single.constraints}
    for c in robust.constraints:
        assert c.shadow_price is not None and prices[c.name] is not None, c.name
        assert math.isclose(c.shadow_price, prices[c.name], rel_tol=1e-2, abs_tol=1e-12), c.name


@families
def test_the_result_plots(
    family: Family, tuned: dict[str, tuner.TuneResult], tmp_path: Path
) -> None:
    fig = tuned[family.type].plot(str(tmp_path / "result.png"))
    assert fig.axes and (tmp_path / "result.png").stat().st_size > 10_000


@families
def test_the_family_is_in_the_request_models(family: Family) -> None:
    """Its system and objectives are members of the unions the registry builds."""
    body = family.example()
    request = tuner.TuneRequest.model_validate(body)
    assert isinstance(request.system, family.system)
    assert isinstance(request.objective, family.objectives)
    assert family.type in json.dumps(OPENAPI["components"]["schemas"]["TuneRequest"])
