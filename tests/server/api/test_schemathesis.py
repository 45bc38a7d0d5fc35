"""Property-based fuzzing of the served OpenAPI document: no request the schema allows (or nearly
allows) makes the live server answer 5xx. Bounded: a few examples per operation."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error

from server.storage import Storage
from tests.server.conftest import publish_synthetic_dataset
from tests.server.live import serve

pytestmark = pytest.mark.slow

TOKEN = "fuzz-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
EXAMPLES_PER_OPERATION = 8


@pytest.fixture(scope="module")
def api_schema(tmp_path_factory: pytest.TempPathFactory) -> Any:
    root: Path = tmp_path_factory.mktemp("fuzz")
    publish_synthetic_dataset(Storage(root / "storage"))  # a real dataset for the routes that find one
    with serve(root / "storage", TOKEN, "--workers", "0", "--backend", "reference") as server:
        yield schemathesis.openapi.from_url(f"{server.url}/openapi.json", headers=AUTH)


def test_no_operation_answers_5xx(api_schema: Any) -> None:
    operations = [r.ok() for r in api_schema.get_all_operations()]
    assert len(operations) == 21
    for operation in operations:

        @given(case=operation.as_strategy())
        @settings(
            max_examples=EXAMPLES_PER_OPERATION,
            deadline=None,
            database=None,
            suppress_health_check=list(HealthCheck),
        )
        def check(case: Any) -> None:
            case.call_and_validate(headers=AUTH, checks=[not_a_server_error], timeout=30)

        check()
