"""Schemathesis against a live server, from the committed openapi.json, on valid and invalid
data, a bounded number of examples an operation: every default check (no server error,
status codes, headers, content types and bodies as the schema says, negative data and
missing or wrong API keys rejected).

One default check is sharpened rather than taken as it is: "schema-valid data is accepted".
Some rules of a request relate fields to each other (the objective must fit the system,
omega*tau within 1e±6, lo < hi in a gain box, a horizon of at most MAX_SAMPLES periods) and
cannot be said in JSON Schema; the service rejects such a request with a 422 whose every
error is a "value_error" of those rules. Any other rejection of schema-valid data (a field
constraint the schema does not state) still fails the test."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.generation.modes import GenerationMode
from schemathesis.specs.openapi.checks import positive_data_acceptance

from api.app import create_app
from api.settings import Settings
from tests.api.servers import serving

KEY = "fuzz-key"
schema = schemathesis.openapi.from_path(Path(__file__).parents[2] / "openapi.json")
schema.config.generation.update(modes=[GenerationMode.POSITIVE, GenerationMode.NEGATIVE])
rejection = schema.config.checks.negative_data_rejection
rejection.expected_statuses = [*rejection.expected_statuses, "413"]  # too large: rejected


@pytest.fixture(scope="module")
def fuzzed_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    # with a key, so that the checks of missing and wrong keys apply too; a short
    # synchronous deadline bounds each fuzzed solve (its answer: "timeout" or a 504)
    settings = Settings(api_keys=frozenset({KEY}), sync_deadline=4.0)
    app = create_app(tmp_path_factory.mktemp("fuzz"), workers=0, settings=settings)
    with serving(app) as url:
        yield url


def valid_data_accepted(ctx: Any, response: Any, case: schemathesis.Case) -> bool | None:
    """Schema-valid data: answered (2xx; 404 for a job id that does not exist; 504 past the
    deadline), or a 422 from the rules that relate fields (every error a "value_error") or
    from a computation that cannot be done in double precision (no field errors: the
    detail names the cause)."""
    if case.meta is None or not case.meta.generation.mode.is_positive:
        return None
    if response.status_code < 300 or response.status_code in (401, 404, 504):
        return None  # 401: the key checks send wrong keys with valid data
    assert response.status_code == 422, response.text[:500]
    errors = response.json().get("errors") or []
    assert all(e["type"] == "value_error" for e in errors), (
        f"schema-valid data rejected: {response.text[:500]}"
    )
    return None


@schema.parametrize()
@settings(
    max_examples=12,
    deadline=None,
    derandomize=True,  # the same examples in CI as here
    suppress_health_check=list(HealthCheck),
)
def test_the_api_keeps_its_schema(case: schemathesis.Case, fuzzed_url: str) -> None:
    case.call_and_validate(
        base_url=fuzzed_url,
        headers={"Authorization": f"Bearer {KEY}"},
        timeout=30,
        excluded_checks=[positive_data_acceptance],
        additional_checks=[valid_data_accepted],
    )
